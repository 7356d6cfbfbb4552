"""Issue 24, "Start-up": ``hftc --help`` must not wait for numba, scipy, numpy, pydantic or
pyarrow (it took 2.9 s because importing the package imported scipy.signal through
control/force.py). The time itself is measured by bench/bench_startup.py; this test keeps
the cause away: the CLI's import and ``--help`` load none of the heavy libraries."""

from __future__ import annotations

import subprocess
import sys

HEAVY = ("numpy", "scipy", "numba", "pydantic", "pyarrow", "matplotlib", "pandas", "fastapi",
         "uvicorn", "nptdms")

PROBE = """
import sys
sys.argv = ["hftc", {args}]
import hydraulic_ftc.cli as c
try:
    c.app()
except SystemExit:
    pass
print("HEAVY:" + ",".join(m for m in {heavy!r} if m in sys.modules))
"""


def _heavy_after(*args: str) -> list[str]:
    code = PROBE.format(args=", ".join(repr(a) for a in args), heavy=HEAVY)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    last = [ln for ln in r.stdout.splitlines() if ln.startswith("HEAVY:")][-1]
    return [m for m in last[len("HEAVY:"):].split(",") if m]


def test_help_loads_no_heavy_library():
    assert _heavy_after("--help") == []


def test_subcommand_help_loads_no_heavy_library():
    for cmd in (("simulate", "--help"), ("rig", "run", "--help"), ("rig", "serve", "--help"),
                ("tune", "gains", "--help"), ("identify", "--help")):
        # typer itself imports pydantic (typer/_adapters.py) to render a command's
        # options; the toolkit's own models are not built
        assert [m for m in _heavy_after(*cmd) if m != "pydantic"] == [], cmd


def test_the_package_still_offers_its_names():
    """The lazy names resolve to the real objects (PEP 562)."""
    code = ("import hydraulic_ftc as hf; from hydraulic_ftc import Bench, load_bench; "
            "from hydraulic_ftc.config import plant_params, DEFAULT_BENCH; "
            "assert hf.simulate.__module__ == 'hydraulic_ftc.sim.simulate'; "
            "assert hf.Result.__name__ == 'Result'; assert load_bench().name; "
            "assert callable(plant_params) and DEFAULT_BENCH.is_file(); print('ok')")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr
