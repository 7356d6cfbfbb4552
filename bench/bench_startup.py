"""Start-up time of the command line (issue 24, "Start-up": ``hftc --help`` <= 0.5 s).

Times whole processes (best and median of ``--repeat`` runs, after one warm-up run):
``hftc --help``, ``hftc simulate --help``, ``python -c "import hydraulic_ftc"``, and which
heavy libraries the CLI's import pulls in. Writes the ``startup`` entry of
``bench/results.json``.

    .venv/bin/python bench/bench_startup.py [--repeat 9]
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_simulator import machine, merge_results  # noqa: E402

BIN = Path(sys.executable).parent
HEAVY = ("numpy", "scipy", "numba", "pydantic", "pyarrow", "matplotlib", "pandas", "fastapi")


def wall(cmd: list[str], repeat: int) -> dict:
    subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True)
        times.append(time.perf_counter() - t0)
    return {"best_s": round(min(times), 4), "median_s": round(statistics.median(times), 4),
            "runs": repeat}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=9)
    a = ap.parse_args()
    hftc = str(BIN / "hftc")
    py = sys.executable
    probe = (f"import sys, hydraulic_ftc.cli; print(','.join(m for m in {HEAVY!r} if m in "
             "sys.modules))")
    heavy = subprocess.run([py, "-c", probe], capture_output=True, text=True,
                           check=True).stdout.strip()
    entry = {
        "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "machine": machine(),
        "hftc_help": wall([hftc, "--help"], a.repeat),
        "hftc_simulate_help": wall([hftc, "simulate", "--help"], a.repeat),
        "import_hydraulic_ftc": wall([py, "-c", "import hydraulic_ftc"], a.repeat),
        "python_bare": wall([py, "-c", "pass"], a.repeat),
        "heavy_modules_imported_by_cli": heavy.split(",") if heavy else [],
        "load_average_1_5_15": [round(x, 2) for x in os.getloadavg()],
        "target": "hftc --help <= 0.5 s (issue 24)",
    }
    for k, v in entry.items():
        print(k, v)
    merge_results("startup", entry)


if __name__ == "__main__":
    main()
