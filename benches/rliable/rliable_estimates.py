#!/usr/bin/env python3
"""rliable's estimates for score matrices, to check moc's report statistics against.

Input (JSON, a file or `moc report --json` output): an object with
  "methods":   {name: [[score of run r on task t for t in tasks] for r in runs]},
  "reference": the method probabilities of improvement are taken against,
  "taus":      thresholds of the performance profile,
and optionally "moc": moc's own estimates in the layout this script writes.

Output (JSON on stdout): per method the IQM and mean with 95% stratified-bootstrap percentile
intervals (rliable's defaults: 50,000 replicates), P(method > reference) with its interval
(2,000 replicates) and the run-score distribution at every tau (2,000 replicates).
With --compare, also checks moc's estimates against rliable's: point estimates to 1e-9,
interval ends within --tolerance (the bootstrap's own Monte Carlo error), and exits 1 on a
disagreement.

Needs: pip install rliable "pandas<3"   (rliable 1.2's `arch` import breaks on pandas 3)
Usage: python benches/rliable/rliable_estimates.py SCORES.json [--compare] [--tolerance 0.025]
"""
import argparse
import json
import sys

import numpy as np
from rliable import library as rly
from rliable import metrics


def estimates(doc, seed):
    np.random.seed(seed)
    methods = {k: np.asarray(v, dtype=float) for k, v in doc["methods"].items()}
    ref = doc["reference"]
    taus = np.asarray(doc["taus"], dtype=float)
    out = {}
    for name, fn in (("iqm", metrics.aggregate_iqm), ("mean", metrics.aggregate_mean)):
        points, cis = rly.get_interval_estimates(methods, fn, reps=50000)
        for m in methods:
            lo, hi = np.ravel(cis[m])
            out.setdefault(m, {})[name] = [float(points[m]), float(lo), float(hi)]
    pairs = {m: (methods[m], methods[ref]) for m in methods if m != ref}
    if pairs:
        points, cis = rly.get_interval_estimates(
            pairs, metrics.probability_of_improvement, reps=2000)
        for m in pairs:
            lo, hi = np.ravel(cis[m])
            out[m]["probability_of_improvement"] = [float(points[m]), float(lo), float(hi)]
    profiles, profile_cis = rly.create_performance_profile(methods, taus, reps=2000)
    for m in methods:
        out[m]["profile"] = [
            [float(p), float(lo), float(hi)]
            for p, lo, hi in zip(profiles[m], profile_cis[m][0], profile_cis[m][1])]
    return out


def compare(ours, theirs, tol):
    bad = []
    for m, stats in theirs.items():
        for key, val in stats.items():
            rows = val if key == "profile" else [val]
            mine = ours.get(m, {}).get(key)
            if mine is None:
                bad.append(f"{m}.{key}: missing in moc's estimates")
                continue
            mine = mine if key == "profile" else [mine]
            for i, (a, b) in enumerate(zip(mine, rows)):
                if abs(a[0] - b[0]) > 1e-9:
                    bad.append(f"{m}.{key}[{i}] point: moc {a[0]} vs rliable {b[0]}")
                for j in (1, 2):
                    if abs(a[j] - b[j]) > tol:
                        bad.append(f"{m}.{key}[{i}] interval end {j}: moc {a[j]} vs rliable {b[j]}")
    return bad


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("scores")
    ap.add_argument("--compare", action="store_true")
    ap.add_argument("--tolerance", type=float, default=0.025)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    with open(args.scores) as f:
        doc = json.load(f)
    theirs = estimates(doc, args.seed)
    print(json.dumps(theirs, indent=1, sort_keys=True))
    if args.compare:
        bad = compare(doc["moc"], theirs, args.tolerance)
        for line in bad:
            print(line, file=sys.stderr)
        print(f"{'DISAGREE' if bad else 'agree'}: {len(bad)} differences", file=sys.stderr)
        sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
