#!/usr/bin/env python3
"""Where a sweep's TriFinger training goals went, per method (docs/results.md's diagnosis).

For every finished run of TASK in RUNS_DIR, from its visits.jsonl (sampled training episodes)
and metrics.csv: the spread of the planned goals' angles (each finger's theta, the goal box's
second coordinate: its standard deviation per finger, averaged over the fingers; uniform over
[-pi, pi] has sd 1.81), the share of goal coordinates at the
goal box's limits, the mean fingertip-to-goal distance at the end of the sampled episodes in
the first and last third of training, and the final evaluation's fractional success.

    python3 benches/diagnostics/trifinger_goals.py RUNS_DIR [TASK]   # TASK: trifinger-reaching
"""
import glob
import json
import math
import os
import statistics as st
import sys


def episode_end_distance(e):
    tips = [p[1] for p in e["points"] if p[0] == "fingertip"]
    goals = [p[1] for p in e["points"] if p[0] == "goal"]
    if not goals or len(tips) != len(goals):
        return None
    return sum(math.dist(a, b) for a, b in zip(tips, goals)) / len(goals)


def run_row(run):
    status = json.load(open(os.path.join(run, "status.json")))
    if status.get("state") != "done":
        return None
    eps = [json.loads(l) for l in open(os.path.join(run, "visits.jsonl")) if '"kind":"episode"' in l]
    goals = [e["goal"] for e in eps if e.get("goal")]
    dists = [d for d in map(episode_end_distance, eps) if d is not None]
    last = open(os.path.join(run, "metrics.csv")).read().strip().splitlines()[-1].split(",")
    env = json.load(open(os.path.join(run, "env.json")))
    box = env.get("goal") or {}
    lo, hi = box.get("low"), box.get("high")
    at_limit = None
    if goals and lo and hi:
        n = sum(1 for g in goals for v, l, h in zip(g, lo, hi) if min(v - l, h - v) <= 1e-4 * (h - l))
        at_limit = n / (len(goals) * len(goals[0]))
    per_finger = [[g[k] for g in goals] for k in range(1, len(goals[0]), 3)] if goals else []
    k = len(dists)
    return {
        "theta_sd": st.mean(st.pstdev(t) for t in per_finger) if len(goals) > 1 else None,
        "at_limit": at_limit,
        "dist_first": sum(dists[: k // 3]) / (k // 3) if k >= 3 else None,
        "dist_last": sum(dists[2 * k // 3 :]) / (k - 2 * k // 3) if k >= 3 else None,
        "final_frac": float(last[2]),
    }


def fmt(values):
    values = [v for v in values if v is not None]
    if not values:
        return "-"
    return f"{min(values):.3f}-{max(values):.3f}" if len(values) > 1 else f"{values[0]:.3f}"


def main():
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    root, task = sys.argv[1], (sys.argv[2] if len(sys.argv) > 2 else "trifinger-reaching")
    by_method = {}
    for run in sorted(glob.glob(os.path.join(root, "runs", f"{task}__*"))):
        method = os.path.basename(run).split("__")[1]
        row = run_row(run)
        if row:
            by_method.setdefault(method, []).append(row)
    print("| method | runs | goal theta sd per finger | goal coordinates at the box limits | end distance, first third | last third | final fractional success |")
    print("|---|---|---|---|---|---|---|")
    for method, rows in by_method.items():
        col = lambda key: fmt([r[key] for r in rows])
        print(f"| {method} | {len(rows)} | {col('theta_sd')} | {col('at_limit')} | {col('dist_first')} | {col('dist_last')} | {col('final_frac')} |")


if __name__ == "__main__":
    main()
