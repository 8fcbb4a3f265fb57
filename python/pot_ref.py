"""Entropic optimal transport with POT: the reference for `models::sinkhorn` (SPEC §4, §9).

Reads one JSON document on stdin:
  {"reg": 1.0, "num_iter_max": N, "stop_thr": 1e-12,
   "cases": [{"kernels": [K_0, ..., K_{n-1}] (each K x K nested lists), "b0": [K], "bn": [K]}, ...]}
and prints {"plans": [pi (K x K nested lists), ...]}, where for each case
  M = K_0 @ ... @ K_{n-1},  C = -log M (+inf where M = 0),  pi = ot.sinkhorn(b0, bn, C, reg).
The product and the cost are computed here, independently of the Rust side.
"""

import json
import os
import sys
from functools import reduce

# Only numpy arrays pass through here: skip POT's probing of the torch/JAX/CuPy/TF backends,
# which costs seconds at import.
for _backend in ("PYTORCH", "JAX", "CUPY", "TENSORFLOW"):
    os.environ.setdefault(f"POT_BACKEND_DISABLE_{_backend}", "1")

import numpy as np
import ot


def main():
    doc = json.load(sys.stdin)
    reg = float(doc.get("reg", 1.0))
    num_iter_max = int(doc.get("num_iter_max", 100000))
    stop_thr = float(doc.get("stop_thr", 1e-12))
    plans = []
    for case in doc["cases"]:
        kernels = [np.asarray(k, dtype=np.float64) for k in case["kernels"]]
        product = reduce(np.matmul, kernels)
        with np.errstate(divide="ignore"):
            cost = -np.log(product)
        a = np.asarray(case["b0"], dtype=np.float64)
        b = np.asarray(case["bn"], dtype=np.float64)
        plan = ot.sinkhorn(a, b, cost, reg, numItermax=num_iter_max, stopThr=stop_thr, warn=False)
        plans.append(plan.tolist())
    json.dump({"plans": plans}, sys.stdout)


if __name__ == "__main__":
    main()
