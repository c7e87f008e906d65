#!/usr/bin/env python3
"""Refit the geometric estimator's temperature and failure share and the fusion weights
offline, from one `morph eval --outcomes` file (version 2 or 3: both carry each spec's
final posterior, which is all this reads). How the defaults were chosen: README, "Calibration".

    morph eval --config T4-NO-SHARE.toml --corpus /tmp/c8 \
        --estimators geometric,pipeline --outcomes /tmp/c8.json
    python3 scripts/fit-calibration.py /tmp/c8.json --t0 4

The eval must run the geometric estimator with `failure_share = 0` at temperature T0: its
posterior is then softmax(evidence / T0), which any other T re-tempers exactly. The fused
posterior for (T, eps, a, b) is [(1 - eps) softmax(evidence / T) + eps / K]^a * pipeline^b,
which is what `geometric^a+pipeline^b` computes at those settings. Needs numpy.
"""
import argparse
import itertools
import json

import numpy as np


def load(path):
    doc = json.load(open(path))
    # Version 3 only added per-joint errors, which this does not read.
    if doc.get("schema") != "morph.eval.outcomes" or doc.get("version") not in (2, 3):
        raise SystemExit(f"{path}: not a version 2 or 3 morph.eval.outcomes document")
    gi, pi = doc["specs"].index("geometric"), doc["specs"].index("pipeline")
    rows = doc["sequences"]
    geo = np.array([r["estimates"][gi]["posterior"] for r in rows])
    pipe = np.array([r["estimates"][pi]["posterior"] for r in rows])
    truth = np.array([r["true_count"] - r["estimates"][gi]["min_links"] for r in rows])
    return geo, pipe, truth


def metrics(post, truth):
    """Accuracy, ECE (10 equal bins on the MAP probability), mean -ln p(true), share >= 0.95."""
    post = post / post.sum(1, keepdims=True)
    right = post.argmax(1) == truth
    conf = post.max(1)
    p_true = post[np.arange(len(truth)), truth]
    bins = np.minimum((conf * 10).astype(int), 9)
    ece = sum(
        (bins == b).mean() * abs(right[bins == b].mean() - conf[bins == b].mean())
        for b in range(10)
        if (bins == b).any()
    )
    nll = -np.log(np.clip(p_true, 1e-300, 1.0)).mean()
    return right.mean(), ece, nll, (p_true >= 0.95).mean()


def fused(geo, pipe, t0, t, eps, a, b):
    with np.errstate(divide="ignore"):
        lg = np.log(geo) * (t0 / t)
        lg -= lg.max(1, keepdims=True)
        g = np.exp(lg)
        g = (1 - eps) * g / g.sum(1, keepdims=True) + eps / geo.shape[1]
        log_post = a * np.log(g) + (b * np.log(pipe) if b > 0 else 0.0)
    return np.exp(log_post - log_post.max(1, keepdims=True))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("outcomes")
    ap.add_argument("--t0", type=float, default=4.0, help="temperature the eval ran at")
    ap.add_argument("--top", type=int, default=10)
    args = ap.parse_args()
    geo, pipe, truth = load(args.outcomes)
    row = "T {:<4} eps {:<5} a {:<4} b {:<4}  acc {:.4f}  ece {:.4f}  nll {:.4f}  p>=0.95 {:.3f}"
    print("geometric alone (T, eps):")
    alone = [
        ((t, e, 1.0, 0.0), metrics(fused(geo, pipe, args.t0, t, e, 1.0, 0.0), truth))
        for t, e in itertools.product([2.5, 3, 3.5, 4, 5], [0, 0.01, 0.02, 0.05])
    ]
    for p, m in sorted(alone, key=lambda x: x[1][2])[: args.top]:
        print(row.format(*p, *m))
    print("fused (T, eps, weights a for geometric, b for pipeline):")
    grid = itertools.product([2.5, 3, 3.5, 4], [0, 0.02], [0.5, 0.6, 0.7, 0.8, 0.9, 1.0], [0.5, 0.6, 0.75, 0.9, 1.0])
    both = [(p, metrics(fused(geo, pipe, args.t0, *p), truth)) for p in grid]
    for p, m in sorted(both, key=lambda x: x[1][2])[: args.top]:
        print(row.format(*p, *m))


if __name__ == "__main__":
    main()
