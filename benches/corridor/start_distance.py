"""Where the planned starts of training episodes go, per method of a corridor sweep.

    /work/main/.venv/bin/python benches/corridor/start_distance.py /work/runs/corridor [--goal 4 4]

Reads every run's `run.json` (method, seed, budget, n_envs, target copies) and the
`visits.jsonl` lines of kind `episode` (the planned start `init` of each training episode,
`t` the env steps when it ended) and prints a markdown table: per method the mean distance of
the planned starts to the goal in the first and the last third of the budget, and their
difference (last - first), each as the mean over seeds with a bootstrap 95% interval over
seeds (10,000 resamples, seed 0). Episodes of target copies (moc's `target_copies`, the last
copies, which run the target task) are left out: they are not the curriculum's starts.
"""

import argparse
import json
import math
import pathlib

import numpy as np


def run_thirds(run_dir: pathlib.Path, goal):
    """(method, seed, mean distance in the first third, in the last third) of one run."""
    run = json.loads((run_dir / "run.json").read_text())
    budget, n_envs = run["budget"], run["n_envs"]
    target_copies = (run.get("curriculum") or {}).get("target_copies", 0)
    first, last = [], []
    with open(run_dir / "visits.jsonl") as f:
        for line in f:
            d = json.loads(line)
            if d["kind"] != "episode" or d.get("init") is None:
                continue
            if d["env"] >= n_envs - target_copies:
                continue
            dist = math.dist(d["init"][:2], goal)
            if d["t"] < budget / 3:
                first.append(dist)
            elif d["t"] >= 2 * budget / 3:
                last.append(dist)
    if not first or not last:
        return None
    return run["method"], run["seed"], float(np.mean(first)), float(np.mean(last))


def bootstrap(values, rng, resamples=10_000):
    """Mean and 95% percentile interval of the mean over seeds."""
    v = np.asarray(values)
    means = v[rng.integers(0, len(v), size=(resamples, len(v)))].mean(axis=1)
    return v.mean(), np.percentile(means, 2.5), np.percentile(means, 97.5)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("sweep", type=pathlib.Path)
    ap.add_argument("--goal", type=float, nargs=2, default=[4.0, 4.0])
    args = ap.parse_args()
    per_method = {}
    for run_dir in sorted((args.sweep / "runs").iterdir()):
        if not (run_dir / "visits.jsonl").exists():
            continue
        row = run_thirds(run_dir, args.goal)
        if row is not None:
            per_method.setdefault(row[0], []).append(row[1:])
    rng = np.random.default_rng(0)
    fmt = lambda m, lo, hi: f"{m:.2f} [{lo:.2f}, {hi:.2f}]"
    print("| method | seeds | first third | last third | last - first |")
    print("|---|---|---|---|---|")
    for method, rows in per_method.items():
        first = [r[1] for r in rows]
        last = [r[2] for r in rows]
        change = [b - a for a, b in zip(first, last)]
        cells = [fmt(*bootstrap(v, rng)) for v in (first, last, change)]
        print(f"| {method} | {len(rows)} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
