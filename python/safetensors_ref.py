"""Reads mindbridge weights bytes with the real `safetensors` package (the differential reference).

Reads one JSON object from stdin: {"hex": "<the safetensors bytes, hex-encoded>"}.
Writes one JSON object:
  {"metadata": {key: value}, "checksum": "sha256:<hex>" (recomputed as models::weights::checksum documents),
   "tensors": {name: {"dtype": "F32", "shape": [..], "values": [flattened, as floats], "torch_sum": float}}}
"""

import hashlib
import json
import os
import struct
import sys
import tempfile

import numpy as np
from safetensors import safe_open
from safetensors.numpy import load


def put(h, data):
    h.update(struct.pack("<Q", len(data)))
    h.update(data)


def checksum(metadata, tensors):
    h = hashlib.sha256()
    for key in sorted(k for k in metadata if k != "checksum"):
        put(h, key.encode())
        put(h, metadata[key].encode())
    for name in sorted(tensors):
        dtype, array = tensors[name]
        put(h, name.encode())
        put(h, dtype.encode())
        h.update(struct.pack("<Q", array.ndim))
        for d in array.shape:
            h.update(struct.pack("<Q", d))
        put(h, np.ascontiguousarray(array).astype(array.dtype.newbyteorder("<")).tobytes())
    return "sha256:" + h.hexdigest()


def main():
    data = bytes.fromhex(json.load(sys.stdin)["hex"])
    arrays = load(data)  # numpy, straight from bytes
    fd, path = tempfile.mkstemp(suffix=".safetensors")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        with safe_open(path, framework="pt") as f:  # torch, from a file
            metadata = f.metadata() or {}
            out = {}
            for name in f.keys():
                dtype = f.get_slice(name).get_dtype()
                out[name] = {
                    "dtype": dtype,
                    "shape": list(arrays[name].shape),
                    "values": [float(v) for v in arrays[name].reshape(-1)],
                    "torch_sum": float(f.get_tensor(name).double().sum()),
                }
            dtypes = {name: (out[name]["dtype"], arrays[name]) for name in arrays}
    finally:
        os.unlink(path)
    print(json.dumps({"metadata": metadata, "checksum": checksum(metadata, dtypes), "tensors": out}))


if __name__ == "__main__":
    main()
