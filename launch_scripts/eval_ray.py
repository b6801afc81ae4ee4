#!/usr/bin/env python3
"""The full evaluation protocol (`loco-eval report`) as Ray tasks.

Each task runs one shard of every sweep and track (`loco-eval report --shard K/N`, one
thread) and hands back its JSON; the driver merges them (`loco-eval merge`) into the same
docs/results.md, CSV, JSON and plots one `loco-eval report` writes: the trials are the
same, bit for bit (each trial has its own seed, whoever runs it).

    .venv/bin/python launch_scripts/eval_ray.py                       # a local Ray cluster, one shard per core
    .venv/bin/python launch_scripts/eval_ray.py --address auto        # the Ray cluster this machine belongs to
    .venv/bin/python launch_scripts/eval_ray.py --address ray://head:10001 --shards 64

On a cluster every node needs this repository at the same path with `loco-eval` built
(cargo build --release -p loco-eval) and the venv's onnxruntime (launch_scripts/setup_venv.sh).
A local cluster stays on loopback (127.0.0.1) and sends no usage statistics.
The same shards run as a Slurm job array without Ray (docs/evaluation.md).
"""
import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LOCO_EVAL = ROOT / "target" / "release" / "loco-eval"


def shard_command(k, n, args, out_dir):
    cmd = [str(LOCO_EVAL), "report", "--shard", f"{k}/{n}", "--threads", "1", "--no-progress", "--json",
           "--manifest", str(Path(args.manifest).resolve()), "--track", args.track,
           "--trials", str(args.trials), "--seed", str(args.seed), "--out", str(out_dir)]
    if args.quick:
        cmd.append("--quick")
    return cmd


def run_shard(k, n, args):
    """One shard, in a scratch directory; returns its report shard's JSON text."""
    with tempfile.TemporaryDirectory(prefix=f"loco_shard_{k}_") as d:
        r = subprocess.run(shard_command(k, n, args, d), cwd=ROOT, capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"shard {k}/{n} failed ({r.returncode}): {r.stderr.strip()[-2000:]}")
        return (Path(d) / f"report.shard-{k}-of-{n}.json").read_text()


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--address", default=None,
                   help="Ray cluster to join (auto, or ray://host:10001); default: start a local one")
    p.add_argument("--shards", type=int, default=None, help="shards (default: the cluster's CPUs)")
    p.add_argument("--manifest", default="policies/manifest.toml")
    p.add_argument("--track", default="assets/tracks/multi_terrain.toml")
    p.add_argument("--trials", type=int, default=25)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="the reduced protocol (tests)")
    p.add_argument("--out", default="docs/results", help="CSV, JSON and plots")
    p.add_argument("--markdown", default="docs/results.md")
    p.add_argument("--keep-shards", default=None, help="also keep the shards' JSON in this directory")
    args = p.parse_args()
    if not LOCO_EVAL.is_file():
        sys.exit(f"eval_ray.py: {LOCO_EVAL} not found: cargo build --release -p loco-eval")
    if args.shards is not None and args.shards < 1:
        sys.exit(f"eval_ray.py: --shards must be at least 1, got {args.shards}")
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    import ray

    t0 = time.time()
    if args.address:
        ray.init(address=args.address, log_to_driver=False)
    else:
        ray.init(_node_ip_address="127.0.0.1", include_dashboard=False, log_to_driver=False,
                 num_cpus=os.cpu_count())
    try:
        n = args.shards or max(1, int(ray.cluster_resources().get("CPU", 1)))
        task = ray.remote(num_cpus=1, max_retries=1)(run_shard)
        texts = ray.get([task.remote(k, n, args) for k in range(n)])
    finally:
        ray.shutdown()
    keep = Path(args.keep_shards) if args.keep_shards else None
    with tempfile.TemporaryDirectory(prefix="loco_shards_") as d:
        shard_dir = keep or Path(d)
        shard_dir.mkdir(parents=True, exist_ok=True)
        files = []
        for k, text in enumerate(texts):
            f = shard_dir / f"report.shard-{k}-of-{n}.json"
            f.write_text(text)
            files.append(str(f))
        subprocess.run([str(LOCO_EVAL), "merge", *files, "--out", args.out, "--markdown", args.markdown], cwd=ROOT, check=True)
    print(f"eval_ray.py: {n} shards on Ray, merged into {args.markdown} and {args.out} in {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
