#!/usr/bin/env python3
"""Learning curves of training runs side by side at equal samples (docs/training.md).

    launch_scripts/compare_runs.py RUN_DIR_OR_LOG [...] [--every 1e6] [--window 20]
                                   [--columns fall_rate,mean_return,unlocked_cells]

Reads each run's train_log.csv and prints, every `--every` samples, the mean of each
column over the `--window` iterations ending there (the logs are noisy per iteration).
A run that has not reached a row's sample count shows '-'. Only the standard library.
"""
import argparse
import csv
import math
import sys
from pathlib import Path


def load(path):
    p = Path(path)
    log = p / "train_log.csv" if p.is_dir() else p
    if not log.is_file():
        sys.exit(f"compare_runs: no training log at {log} (give a run directory or its train_log.csv)")
    with open(log) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        sys.exit(f"compare_runs: {log} has no iterations yet")
    return (p.name if p.is_dir() else p.parent.name), rows


def value(row, col):
    v = row.get(col, "")
    try:
        return float(v)
    except ValueError:
        return math.nan


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--every", type=float, default=1e6, help="samples between rows (default 1e6)")
    ap.add_argument("--window", type=int, default=20, help="iterations averaged per row (default 20)")
    ap.add_argument("--columns", default="fall_rate,mean_return,unlocked_cells,mean_difficulty")
    a = ap.parse_args()
    if not (a.every > 0 and a.window >= 1):
        sys.exit("compare_runs: --every must be > 0 and --window >= 1")
    runs = [load(r) for r in a.runs]
    cols = [c.strip() for c in a.columns.split(",") if c.strip()]
    for name, rows in runs:
        missing = [c for c in cols if c not in rows[0]]
        if missing and missing != ["mean_difficulty"]:
            sys.exit(f"compare_runs: {name} has no column(s) {', '.join(missing)} (columns: {', '.join(rows[0])})")
    last = max(value(rows[-1], "samples") for _, rows in runs)
    header = ["samples (M)"] + [f"{name} {c}" for name, _ in runs for c in cols]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    k = 1
    while k * a.every <= last + 1:
        target = k * a.every
        cells = [f"{target / 1e6:.1f}"]
        for _, rows in runs:
            upto = [r for r in rows if value(r, "samples") <= target]
            reached = value(rows[-1], "samples") >= target
            window = upto[-a.window:]
            for c in cols:
                vals = [value(r, c) for r in window]
                vals = [v for v in vals if not math.isnan(v)]
                if not reached or not vals:
                    cells.append("-")
                else:
                    m = sum(vals) / len(vals)
                    cells.append(f"{m:.0f}" if c == "unlocked_cells" else f"{m:.3f}")
        print("| " + " | ".join(cells) + " |")
        k += 1


if __name__ == "__main__":
    main()
