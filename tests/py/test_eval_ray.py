"""`launch_scripts/eval_ray.py`: the report protocol as Ray tasks on a local Ray cluster
(loopback only; the test command runs tests/py in a loopback-only network namespace)
equals the single-process `loco-eval report`."""
import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
LOCO_EVAL = ROOT / "target" / "release" / "loco-eval"


def comparable(md, out_dir):
    """The report without what differs by construction: the command line, the wall time
    and thread count, and the directory its links point to."""
    lines = [l for l in md.read_text().splitlines() if "wall-clock" not in l and not l.startswith("loco-eval ")]
    return [l.replace(out_dir.name + "/", "DIR/") for l in lines]


def test_the_ray_run_of_the_report_equals_the_single_process_report(tmp_path):
    single, ray_out = tmp_path / "single", tmp_path / "ray"
    subprocess.run([str(LOCO_EVAL), "report", "--quick", "--no-progress", "--out", str(single), "--markdown",
                    str(tmp_path / "single.md")], cwd=ROOT, check=True, timeout=600, capture_output=True)
    r = subprocess.run([sys.executable, str(ROOT / "launch_scripts" / "eval_ray.py"), "--quick", "--shards", "3",
                        "--out", str(ray_out), "--markdown", str(tmp_path / "ray.md"), "--keep-shards", str(tmp_path / "shards")],
                       cwd=ROOT, timeout=900, capture_output=True, text=True, env=dict(os.environ, RAY_USAGE_STATS_ENABLED="0"))
    assert r.returncode == 0, r.stderr[-3000:]
    assert "3 shards on Ray" in r.stdout, r.stdout
    assert sorted(p.name for p in (tmp_path / "shards").iterdir()) == [f"report.shard-{k}-of-3.json" for k in range(3)]
    csvs = sorted(p.name for p in single.glob("*.csv"))
    assert "track_selector_proprioceptive.csv" in csvs and len(csvs) >= 10, csvs
    for name in csvs:
        assert (ray_out / name).read_bytes() == (single / name).read_bytes(), name
    assert comparable(tmp_path / "ray.md", ray_out) == comparable(tmp_path / "single.md", single)
