"""scikit-learn KMeans on the sample rhp-cluster exported (.npy, n x 50 float32).

Same k, same number of k-means++ initialisations, same tolerance and iteration cap as the
rhp-cluster run. Prints one JSON line: fit seconds, sklearn's inertia_, the inertia recomputed
in float64 from its centres, iterations.
"""
import argparse
import json
import time

import numpy as np
from sklearn.cluster import KMeans


def inertia64(x, centres):
    """Sum over rows of the squared distance to the nearest centre, in float64 (chunked)."""
    c = centres.astype(np.float64)
    cn = (c * c).sum(axis=1)
    total = 0.0
    for start in range(0, x.shape[0], 65536):
        xb = x[start:start + 65536].astype(np.float64)
        d = (xb * xb).sum(axis=1)[:, None] - 2.0 * xb @ c.T + cn[None, :]
        total += np.maximum(d.min(axis=1), 0.0).sum()
    return float(total)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("npy")
    p.add_argument("--k", type=int, default=100)
    p.add_argument("--inits", type=int, default=4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tol", type=float, default=1e-4)
    p.add_argument("--max-iter", type=int, default=300)
    p.add_argument("--verbose", type=int, default=0,
                   help="scikit-learn's verbosity (1: the inertia of every iteration, on stdout)")
    a = p.parse_args()
    x = np.load(a.npy)
    km = KMeans(n_clusters=a.k, init="k-means++", n_init=a.inits, tol=a.tol,
                max_iter=a.max_iter, random_state=a.seed, algorithm="lloyd", verbose=a.verbose)
    t0 = time.perf_counter()
    km.fit(x)
    fit_s = time.perf_counter() - t0
    print(json.dumps({
        "n": int(x.shape[0]), "d": int(x.shape[1]), "k": a.k, "inits": a.inits,
        "fit_s": fit_s, "inertia": float(km.inertia_),
        "inertia64": inertia64(x, km.cluster_centers_), "n_iter": int(km.n_iter_),
    }))


if __name__ == "__main__":
    main()
