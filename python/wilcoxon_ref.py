"""Reference for harness::paired's differential test: scipy.stats.wilcoxon(x, y) with its defaults.

Reads {"cases": [[d1, d2, ...], ...]} (paired differences) on stdin and prints {"scipy": version,
"results": [{"statistic": s, "p_value": p}, ...]}, one per case in order, from wilcoxon(x = d, y = 0)
(so scipy's x - y is d to the bit); a NaN is printed as null (JSON has no NaN).
"""

import json
import math
import sys
import warnings

import numpy as np
import scipy
from scipy import stats


def number(v):
    v = float(v)
    return None if math.isnan(v) else v


def main():
    cases = json.load(sys.stdin)["cases"]
    results = []
    with warnings.catch_warnings():
        # all-zero differences above 13 pairs: scipy divides 0 by 0 and warns
        warnings.simplefilter("ignore", RuntimeWarning)
        for case in cases:
            d = np.asarray(case, dtype=np.float64)
            res = stats.wilcoxon(d, np.zeros_like(d))
            results.append({"statistic": number(res.statistic), "p_value": number(res.pvalue)})
    json.dump({"scipy": scipy.__version__, "results": results}, sys.stdout)


if __name__ == "__main__":
    main()
