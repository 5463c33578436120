#!/usr/bin/env python3
"""Writes tests/data/uncertainty_acts/ranking_reference.json, the reference values of tests/it/uncertainty_acts.rs:

- AUROC from scikit-learn's roc_auc_score on two fixed-seed samples (continuous scores, and the same scores
  rounded to one decimal so that ties occur);
- AURC and selective means (the mean of a value over the k most certain detections, ties averaged over random
  orders) from an independent NumPy implementation, cross-checked here by Monte-Carlo tie-breaking;
- chi-square(3) and F(3, n - 3) CDF values from scipy.stats.

Run once: python3 scripts/make_ranking_reference.py (numpy, scipy, scikit-learn from PyPI). Tests never call it.
"""
import json
import pathlib

import numpy as np
import scipy
import scipy.stats
import sklearn
from sklearn.metrics import roc_auc_score

SEED = 20261218
OUT = pathlib.Path(__file__).resolve().parent.parent / "tests/data/uncertainty_acts/ranking_reference.json"


def selective_means(u, v):
    """Per k = 1..n the mean of v over the k lowest u, ties averaged (expectation over random tie orders)."""
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    order = np.argsort(u, kind="stable")
    us, vs = u[order], v[order]
    out = np.empty(len(u))
    start = 0
    before = 0.0
    while start < len(u):
        end = start
        while end < len(u) and us[end] == us[start]:
            end += 1
        g = end - start
        gsum = float(vs[start:end].sum())
        for k in range(start + 1, end + 1):
            out[k - 1] = (before + (k - start) * gsum / g) / k
        before += gsum
        start = end
    return out


def monte_carlo_selective_means(u, v, rng, reps=20000):
    acc = np.zeros(len(u))
    for _ in range(reps):
        perm = rng.permutation(len(u))
        order = perm[np.argsort(np.asarray(u)[perm], kind="stable")]
        acc += np.cumsum(np.asarray(v)[order]) / np.arange(1, len(u) + 1)
    return acc / reps


def main():
    rng = np.random.default_rng(SEED)
    n = 200
    wrong = rng.random(n) < 0.3
    scores = wrong * 0.8 + rng.normal(size=n)
    ar = np.clip(1.0 - 0.6 * wrong - 0.1 * rng.random(n), 0.0, 1.0)
    tied = np.round(scores, 1)
    samples = []
    for name, s in [("continuous", scores), ("tied", tied)]:
        loss = wrong.astype(np.float64)
        risk = selective_means(s, loss)
        if name == "tied":
            mc = monte_carlo_selective_means(s, loss, np.random.default_rng(SEED + 1))
            assert np.max(np.abs(mc - risk)) < 0.01, np.max(np.abs(mc - risk))
        else:
            direct = np.cumsum(loss[np.argsort(s, kind="stable")]) / np.arange(1, n + 1)
            assert np.max(np.abs(direct - risk)) < 1e-12
        sel_ar = selective_means(s, ar)
        samples.append({
            "name": name,
            "scores": [float(x) for x in s],
            "wrong": [bool(x) for x in wrong],
            "ar": [float(x) for x in ar],
            "auroc_sklearn": float(roc_auc_score(wrong, s)),
            "aurc": float(risk.mean()),
            "risk_at_k": {str(k): float(risk[k - 1]) for k in (1, 50, 100, 160, 200)},
            "ar_at_k": {str(k): float(sel_ar[k - 1]) for k in (1, 100, 160, 200)},
        })
    xs = [0.01, 0.3518463, 1.0, 2.365973884, 3.0, 7.814727903, 20.0, 50.0]
    chi2 = [{"x": x, "cdf": float(scipy.stats.chi2.cdf(x, 3))} for x in xs]
    f = [{"x": x, "dfd": d, "cdf": float(scipy.stats.f.cdf(x, 3, d))} for x in (0.2, 1.0, 3.5) for d in (1, 7, 29)]
    doc = {
        "made_by": "scripts/make_ranking_reference.py",
        "seed": SEED,
        "versions": {"numpy": np.__version__, "scipy": scipy.__version__, "scikit-learn": sklearn.__version__},
        "samples": samples,
        "chi2_3_cdf": chi2,
        "f_3_cdf": f,
    }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(doc, indent=1) + "\n")
    print(OUT, [(s["name"], s["auroc_sklearn"], s["aurc"]) for s in samples])


if __name__ == "__main__":
    main()
