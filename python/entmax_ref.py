"""α-entmax values and input gradients from the deep-spin `entmax` package (the differential reference).

Reads one JSON document from stdin:
  {"cases": [{"fn": "bisect" | "entmax15" | "sparsemax", "alpha": float (bisect only), "dim": int,
              "dtype": "float32" | "float64", "shape": [int, ...],
              "x": [flat row-major values, null = -inf], "w": [flat row-major weights]}, ...]}
Writes one JSON document: {"cases": [{"p": [flat values], "grad": [flat dL/dx]}, ...]} where
L = sum(w * p) and the gradient comes from torch autograd through the package's functions.
Non-finite outputs are written as null (JSON has no NaN) so the caller fails loudly.
"""

import json
import math
import sys

import torch
from entmax import entmax15, entmax_bisect, sparsemax

DTYPES = {"float32": torch.float32, "float64": torch.float64}


def finite_or_none(values):
    return [v if math.isfinite(v) else None for v in values]


def run_case(case):
    dtype = DTYPES[case["dtype"]]
    x = torch.tensor(
        [float("-inf") if v is None else v for v in case["x"]], dtype=torch.float64
    ).reshape(case["shape"])
    x = x.to(dtype).requires_grad_(True)
    w = torch.tensor(case["w"], dtype=torch.float64).reshape(case["shape"]).to(dtype)
    dim = case["dim"]
    name = case["fn"]
    if name == "bisect":
        p = entmax_bisect(x, alpha=case["alpha"], dim=dim)
    elif name == "entmax15":
        p = entmax15(x, dim=dim)
    elif name == "sparsemax":
        p = sparsemax(x, dim=dim)
    else:
        raise ValueError(f"unknown fn {name!r}: use bisect, entmax15 or sparsemax")
    (p * w).sum().backward()
    return {
        "p": finite_or_none(p.detach().double().flatten().tolist()),
        "grad": finite_or_none(x.grad.double().flatten().tolist()),
    }


def main():
    doc = json.load(sys.stdin)
    out = {"cases": [run_case(c) for c in doc["cases"]]}
    json.dump(out, sys.stdout, allow_nan=False)


if __name__ == "__main__":
    main()
