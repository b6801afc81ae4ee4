#!/usr/bin/env python3
"""Learning curves of two or more training runs side by side at equal samples.

    .venv-rsl/bin/python launch_scripts/compare_ppo.py --out docs/ppo_crosscheck \\
        loco-train=runs/ppo_crosscheck/loco_train/train_log.csv rsl_rl=runs/ppo_crosscheck/rsl_rl/train_log.csv

Each LABEL=CSV is a `train_log.csv` of `loco-train train` or of launch_scripts/train_rsl_rl.py
(same column names). Writes OUT/curves.png (mean episode return, vx and wz tracking errors,
unlocked curriculum cells, fall rate and action std against samples; light: per iteration, dark: a 10-iteration
moving mean) and prints a markdown table of the same at a few sample counts.
"""
import argparse
import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

# (column, plot title, table header)
PANELS = [
    ("mean_return", "mean episode return", "return"),
    ("vx_error", "|vx_cmd - vx|, m/s (rollout mean)", "vx error (m/s)"),
    ("wz_error", "|wz_cmd - wz|, rad/s (rollout mean)", "wz error (rad/s)"),
    ("unlocked_cells", "unlocked curriculum cells (of 625)", "cells"),
    ("fall_rate", "falls per finished episode", "falls"),
    ("action_std", "action std (mean over joints)", "action std"),
]
SMOOTH = 10


def load(path):
    with open(path) as f:
        rows = list(csv.DictReader(f))
    out = {}
    for key in ["samples", "wall_s"] + [k for k, _, _ in PANELS]:
        out[key] = np.array([float(r[key]) if r.get(key) not in (None, "") else np.nan for r in rows])
    return out


def moving_mean(x, n):
    if len(x) < n:
        return x
    return np.convolve(x, np.ones(n) / n, mode="valid")


def at(run, key, samples):
    """The moving mean of `key` at the last iteration with at most `samples` samples."""
    k = np.searchsorted(run["samples"], samples, side="right") - 1
    if k < 0:
        return float("nan")
    lo = max(0, k - SMOOTH + 1)
    return float(np.nanmean(run[key][lo : k + 1]))


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", help="LABEL=train_log.csv")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--at", default="0.6,1.2,2.4,3.6", help="sample counts (millions) for the table")
    args = p.parse_args()
    runs = {}
    for spec in args.runs:
        label, path = spec.split("=", 1)
        runs[label] = load(path)
    args.out.mkdir(parents=True, exist_ok=True)
    cols = 3
    rows = (len(PANELS) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 4 * rows))
    axes = axes.ravel()
    for ax in axes[len(PANELS):]:
        ax.set_visible(False)
    for ax, (key, title, _) in zip(axes, PANELS):
        for k, (label, run) in enumerate(runs.items()):
            colour = f"C{k}"
            x = run["samples"] / 1e6
            ax.plot(x, run[key], color=colour, alpha=0.25, linewidth=0.8)
            m = moving_mean(run[key], SMOOTH)
            ax.plot(x[len(x) - len(m):], m, color=colour, label=label)
        ax.set_title(title)
        ax.set_xlabel("samples (millions)")
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(args.out / "curves.png", dpi=110)
    points = [float(v) * 1e6 for v in args.at.split(",")]
    print("| run | samples | " + " | ".join(h for _, _, h in PANELS) + " | wall-clock |")
    print("|---|---|" + "---|" * (len(PANELS) + 1))
    for s in points:
        for label, run in runs.items():
            cells = [f"{at(run, key, s):.3f}" if key != "unlocked_cells" else f"{at(run, key, s):.0f}" for key, _, _ in PANELS]
            wall = at(run, "wall_s", s)
            print(f"| {label} | {s / 1e6:.1f} M | " + " | ".join(cells) + f" | {wall / 60:.1f} min |")
    print(f"compare_ppo.py: {args.out / 'curves.png'}")


if __name__ == "__main__":
    main()
