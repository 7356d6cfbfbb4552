"""Benchmark of `hftc robustness` (issue 10: "Monte Carlo, 1000 runs ...: wall time on 2 cores
and speed-up 1 -> 2 workers").

Run: ``.venv/bin/python bench/bench_robustness.py [--runs 1000] [--speedup-runs 100]``.
Writes the ``robustness`` entry of ``bench/results.json`` (other entries are kept).

1. the default study with ``--runs N --workers 2`` (Dask LocalCluster): wall time of the
   command, the study's own figures per scenario (nominal RMS, p95, p95 / nominal, failures);
2. the speed-up: the same study with ``--runs M`` on 1 and on 2 workers, wall time of each.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bench_simulator import machine, merge_results  # noqa: E402


def study(runs: int, workers: int) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(HERE.parent / "src") + os.pathsep + env.get("PYTHONPATH", "")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "rob"
        t0 = time.perf_counter()
        p = subprocess.run([sys.executable, "-c", "from hydraulic_ftc.cli import app; app()",
                            "robustness", "--runs", str(runs), "--workers", str(workers),
                            "--out", str(out)], env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if p.returncode != 0:
            raise RuntimeError(p.stdout[-2000:] + p.stderr[-2000:])
        summ = json.loads((out / "summary.json").read_text())
    return {"runs": runs, "workers": workers, "wall_s": wall, "exit_code": p.returncode,
            "summary": summ}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--speedup-runs", type=int, default=100)
    a = ap.parse_args()
    entry = {"date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
             "machine": machine(),
             "how": "hftc robustness (default study: 3 scenarios x draws, 10 s sine each) as a "
                    "subprocess, wall time of the whole command (start-up and report included)"}
    print(f"study --runs {a.runs} --workers 2 ...", flush=True)
    entry["study"] = study(a.runs, 2)
    print(json.dumps({k: v for k, v in entry["study"].items() if k != "summary"}), flush=True)
    sp = {}
    for w in (1, 2):
        print(f"speed-up: --runs {a.speedup_runs} --workers {w} ...", flush=True)
        r = study(a.speedup_runs, w)
        sp[f"workers_{w}_wall_s"] = r["wall_s"]
    sp["runs"] = a.speedup_runs
    sp["speedup_1_to_2"] = sp["workers_1_wall_s"] / sp["workers_2_wall_s"]
    entry["speedup"] = sp
    print(json.dumps(sp), flush=True)
    merge_results("robustness", entry)


if __name__ == "__main__":
    main()
