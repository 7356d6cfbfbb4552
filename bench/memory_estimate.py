"""Peak memory of ``hftc simulate`` against the run-size guard's own estimate (issue 20).

The guard (:func:`hydraulic_ftc.limits.check_memory`) refuses a run whose estimated peak
exceeds ``HFTC_MAX_RUN_MB``; the estimate must be within 20 % of the measured peak, or the
guard lets through runs that need far more than its limit. Each case runs ``hftc simulate``
in a child process and takes that child's peak resident set (``os.wait4`` ru_maxrss).

Writes the ``memory_estimate`` entry of ``bench/results.json``.

    .venv/bin/python bench/memory_estimate.py            # the default cases (~10 min)
    .venv/bin/python bench/memory_estimate.py --quick    # two short cases
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_simulator import machine, merge_results  # noqa: E402

HFTC = Path(sys.executable).with_name("hftc")


def peak_of(cmd: list[str]) -> tuple[float, float, int]:
    """(peak RSS [MiB], wall [s], exit code) of one child process."""
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, ru = os.wait4(p.pid, 0)
    p.returncode = os.waitstatus_to_exitcode(status)
    return ru.ru_maxrss / 1024.0, time.perf_counter() - t0, p.returncode


def estimate_mib(controller: str, duration: float, plot: bool) -> float:
    from hydraulic_ftc import limits
    from hydraulic_ftc.control import iarc_controller as ic

    n = duration * 1000.0 + 1
    return limits.run_bytes(n, n_diag=ic.N_DIAG if controller == "iarc" else 0,
                            plot=plot) / 2**20


CASES = [("iarc", 30.0, False), ("iarc", 300.0, False), ("iarc", 600.0, False),
         ("iarc", 600.0, True), ("baseline", 300.0, False), ("baseline", 600.0, True)]
QUICK = [("iarc", 30.0, False), ("iarc", 120.0, True)]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    rows = []
    for controller, duration, plot in (QUICK if a.quick else CASES):
        with tempfile.TemporaryDirectory() as d:
            cmd = [str(HFTC), "simulate", "--controller", controller, "--scenario", "nominal",
                   "--trajectory", "sine", "--duration", f"{duration:g}",
                   "--out", str(Path(d) / "run"), "--plot" if plot else "--no-plot"]
            peak, wall, rc = peak_of(cmd)
        est = estimate_mib(controller, duration, plot)
        row = {"controller": controller, "duration_s": duration, "plot": plot,
               "measured_peak_mib": round(peak, 1), "estimate_mib": round(est, 1),
               "estimate_over_measured": round(est / peak, 3), "wall_s": round(wall, 1),
               "exit_code": rc}
        print(row, flush=True)
        rows.append(row)
    ratios = [r["estimate_over_measured"] for r in rows]
    merge_results("memory_estimate", {
        "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "machine": machine(),
        "what": "peak RSS of `hftc simulate` (child process, os.wait4 ru_maxrss) against "
                "hydraulic_ftc.limits.run_bytes; target: within 20 % (issue 20)",
        "cases": rows,
        "ratio_min": min(ratios), "ratio_max": max(ratios),
    })


if __name__ == "__main__":
    main()
