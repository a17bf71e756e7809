#!/usr/bin/env python3
"""rliable's estimates for score matrices, to check moc's report statistics against.

Input (JSON): an object with
  "methods":   {name: [[score of run r on task t for t in tasks] for r in runs]},
  "reference": the method probabilities of improvement are taken against (or null),
  "taus":      thresholds of the performance profile,
and optionally "moc": moc's own estimates in the layout this script writes; or
`moc report DIR --json`'s DIR/report.json, whose "metrics" holds one such object per metric
(each is checked, and the output is keyed by metric).

Output (JSON on stdout): per method the IQM and mean with 95% stratified-bootstrap percentile
intervals (rliable's defaults: 50,000 replicates), P(method > reference) with its interval
(2,000 replicates) and the run-score distribution at every tau (2,000 replicates).
With --compare, also checks moc's estimates against rliable's: point estimates to 1e-9,
interval ends within --tolerance of rliable's or inside the range rliable's end takes within
its Monte Carlo error (the replicates' quantiles at the end's level +- 4 standard errors: a
statistic of few runs takes few values, and its ends jump a whole step between bootstraps),
and exits 1 on a disagreement.

Needs: pip install rliable "pandas<3"   (rliable 1.2's `arch` import breaks on pandas 3)
Usage: python benches/rliable/rliable_estimates.py SCORES.json [--compare] [--tolerance 0.025]
"""
import argparse
import json
import sys

import numpy as np
from rliable import library as rly
from rliable import metrics


# The levels of the 95% percentile interval's ends.
LEVELS = (0.025, 0.975)


def bootstrap(bs, func, reps, point):
    """[point, low, high] of rliable's percentile interval (what its get_interval_estimates
    returns: numpy's linearly interpolated percentiles of `reps` replicates), and per end the
    range of values that end takes within its Monte Carlo error: the replicates' quantiles at
    the level +- 4 standard errors of an empirical CDF (two independent bootstraps of `reps`
    replicates, rliable's and moc's). A statistic of few runs takes few values (P of 3 x 3
    runs: multiples of 1/9), and there an end jumps a whole step between bootstraps."""
    stats = np.asarray(bs.apply(func, reps=reps), dtype=float)
    stats = stats.reshape(reps, -1)
    point = np.atleast_1d(np.asarray(point, dtype=float))
    rows = []
    for i in range(stats.shape[1]):
        col = stats[:, i]
        ends, bands = [], []
        for q in LEVELS:
            err = 4.0 * np.sqrt(q * (1.0 - q) * 2.0 / reps)
            ends.append(float(np.percentile(col, 100.0 * q)))
            bands.append([float(np.percentile(col, 100.0 * max(q - err, 0.0))),
                          float(np.percentile(col, 100.0 * min(q + err, 1.0)))])
        rows.append(([float(point[i]), ends[0], ends[1]], bands))
    return rows


def estimates(doc, seed):
    """rliable's estimates of one score document, and the Monte Carlo bands of their ends."""
    np.random.seed(seed)
    methods = {k: np.asarray(v, dtype=float) for k, v in doc["methods"].items()}
    ref = doc["reference"]
    taus = np.asarray(doc["taus"], dtype=float)
    out, bands = {}, {}

    def put(m, key, rows, profile=False):
        out.setdefault(m, {})[key] = [r[0] for r in rows] if profile else rows[0][0]
        bands.setdefault(m, {})[key] = [r[1] for r in rows] if profile else rows[0][1]

    for name, fn in (("iqm", metrics.aggregate_iqm), ("mean", metrics.aggregate_mean)):
        for m, x in methods.items():
            put(m, name, bootstrap(rly.StratifiedBootstrap(x), fn, 50000, fn(x)))
    if ref is not None:
        for m, x in methods.items():
            if m == ref:
                continue
            y = methods[ref]
            bs = rly.StratifiedIndependentBootstrap(x, y)
            put(m, "probability_of_improvement",
                bootstrap(bs, metrics.probability_of_improvement, 2000,
                          metrics.probability_of_improvement(x, y)))
    profile = lambda x: rly.score_distributions(x, taus)
    for m, x in methods.items():
        put(m, "profile", bootstrap(rly.StratifiedBootstrap(x), profile, 2000, profile(x)),
            profile=True)
    return out, bands


def compare(ours, theirs, bands, tol):
    """moc's points must equal rliable's; each interval end must be within `tol` of rliable's
    or inside the range that end takes within its Monte Carlo error."""
    bad = []
    for m, stats in theirs.items():
        for key, val in stats.items():
            rows = val if key == "profile" else [val]
            band_rows = bands[m][key] if key == "profile" else [bands[m][key]]
            mine = ours.get(m, {}).get(key)
            if mine is None:
                bad.append(f"{m}.{key}: missing in moc's estimates")
                continue
            mine = mine if key == "profile" else [mine]
            if len(mine) != len(rows):
                bad.append(f"{m}.{key}: moc has {len(mine)} values, rliable {len(rows)}")
                continue
            for i, (a, b, band) in enumerate(zip(mine, rows, band_rows)):
                if abs(a[0] - b[0]) > 1e-9:
                    bad.append(f"{m}.{key}[{i}] point: moc {a[0]} vs rliable {b[0]}")
                for j in (1, 2):
                    lo, hi = band[j - 1]
                    if abs(a[j] - b[j]) > tol and not lo - 1e-9 <= a[j] <= hi + 1e-9:
                        bad.append(f"{m}.{key}[{i}] interval end {j}: moc {a[j]} vs rliable "
                                   f"{b[j]} (within its Monte Carlo error: [{lo}, {hi}])")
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
    # A report.json holds one document per metric; a plain document is one.
    docs = doc["metrics"] if "metrics" in doc else {None: doc}
    out, bad, checked = {}, [], 0
    for key, d in docs.items():
        if not d["methods"]:
            continue
        theirs, bands = estimates(d, args.seed)
        out[key] = theirs
        if args.compare:
            prefix = "" if key is None else f"{key}: "
            bad += [prefix + line for line in compare(d["moc"], theirs, bands, args.tolerance)]
            checked += sum(
                len(v) if k == "profile" else 1 for s in theirs.values() for k, v in s.items())
    print(json.dumps(out[None] if None in out else out, indent=1, sort_keys=True))
    if args.compare:
        for line in bad:
            print(line, file=sys.stderr)
        print(f"{'DISAGREE' if bad else 'agree'}: {len(bad)} differences in {checked} estimates "
              f"over {len(out)} metric(s)", file=sys.stderr)
        sys.exit(1 if bad or not checked else 0)


if __name__ == "__main__":
    main()
