"""Tests of hydraulic_ftc.trajectories (reference trajectories, thesis 8.1, 8.3, 11.3, F.1.2)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hydraulic_ftc import trajectories as tr
from hydraulic_ftc.errors import TrajectoryError

DT = 1e-3


@pytest.fixture(scope="module")
def built() -> dict[str, tr.Trajectory]:
    """Every named trajectory with its default arguments, built once."""
    return {name: tr.make(name) for name in tr.TRAJECTORY_NAMES}


def _rel_derivative_error(y: np.ndarray, dy: np.ndarray, dt: float) -> float:
    """max |d/dt y (2nd-order central differences) - dy| relative to max |dy|."""
    num = np.gradient(y, dt, edge_order=2)
    return float(np.max(np.abs(num - dy)) / max(np.max(np.abs(dy)), 1e-12))


def _band_energy_fraction(a: np.ndarray, dt: float, lo: float, hi: float) -> float:
    spec = np.abs(np.fft.rfft(a)) ** 2
    f = np.fft.rfftfreq(a.size, dt)
    return float(spec[(f >= lo) & (f <= hi)].sum() / spec.sum())


# ------------------------------------------------------------------ every builder
@pytest.mark.parametrize("name", tr.TRAJECTORY_NAMES)
def test_grid_and_start_at_rest(built: dict[str, tr.Trajectory], name: str) -> None:
    traj = built[name]
    assert traj.name == name
    assert traj.t[0] == 0.0
    assert traj.dt == pytest.approx(DT)
    np.testing.assert_allclose(np.diff(traj.t), DT, rtol=1e-9)
    for arr in (traj.x, traj.v, traj.a, traj.j):
        assert arr.shape == traj.t.shape
        assert np.all(np.isfinite(arr))
    # starts at x0 = 0 at rest, with zero acceleration and jerk (smooth start)
    assert traj.x[0] == pytest.approx(0.0, abs=1e-12)
    for arr in (traj.v, traj.a, traj.j):
        assert arr[0] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("name", tr.TRAJECTORY_NAMES)
def test_derivatives_consistent(built: dict[str, tr.Trajectory], name: str) -> None:
    traj = built[name]
    if name == "constant":
        assert not traj.v.any() and not traj.a.any() and not traj.j.any()
        return
    assert _rel_derivative_error(traj.x, traj.v, traj.dt) < 1e-3
    assert _rel_derivative_error(traj.v, traj.a, traj.dt) < 1e-3
    # jerk of the septic steps has a kink (snap jumps) at each step end: O(dt) there
    assert _rel_derivative_error(traj.a, traj.j, traj.dt) < 5e-3


@pytest.mark.parametrize("name", tr.TRAJECTORY_NAMES)
def test_x0_offset(name: str) -> None:
    kw = {"duration": 25.0} if name != "mixed" else {}
    base = tr.make(name, **kw)
    shifted = tr.make(name, x0=-0.05, **kw)
    np.testing.assert_allclose(shifted.x, base.x - 0.05, atol=1e-15)
    np.testing.assert_array_equal(shifted.v, base.v)
    assert shifted.x[0] == pytest.approx(-0.05)


@pytest.mark.parametrize("name", ["optimisation", "pulse", "constant"])
def test_same_position_stop_at_rest(built: dict[str, tr.Trajectory], name: str) -> None:
    # optimisation: ch. 8.3 "start and stop at the same position"; pulse: back to x0
    traj = built[name]
    assert traj.x[-1] == pytest.approx(traj.x[0], abs=1e-12)
    for arr in (traj.v, traj.a, traj.j):
        assert arr[-1] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("name", tr.TRAJECTORY_NAMES)
def test_within_bench_stroke(built: dict[str, tr.Trajectory], name: str) -> None:
    # usable travel of the bench about +-0.2 m (ch. 1.2: 400 mm load-cylinder stroke)
    tr.check_within_stroke(built[name], -0.2, 0.2)


# ------------------------------------------------------------------ optimisation
def test_optimisation_peaks_and_spectrum(built: dict[str, tr.Trajectory]) -> None:
    traj = built["optimisation"]
    assert traj.duration == pytest.approx(25.0)  # ch. 8.3: extended to 25 s
    # app. B: "acceleration of up to 0.25 m/s^2"
    assert 0.2 <= np.max(np.abs(traj.a)) <= 0.3
    # app. B / 8.2: valve flow up to ~0.15 m/s; 7750 N load sizing -> ~0.13 m/s
    assert 0.12 <= np.max(np.abs(traj.v)) <= 0.18
    assert np.max(np.abs(traj.x)) <= 0.15
    # ch. 8.1 / D.1: "frequencies of 1-4 Hz on the acceleration"
    assert _band_energy_fraction(traj.a, traj.dt, 0.8, 4.5) >= 0.90
    # ch. 8.3: low reference velocity at 27-34 s of the 50 s run = 2-9 s of the cycle
    window = (traj.t >= 2.0) & (traj.t <= 8.5)
    assert np.max(np.abs(traj.v[window])) < 0.02


def test_optimisation_repeats_to_fill_duration() -> None:
    # ch. 8.3: 50 s simulation, "allowing the trajectory to be run twice"
    one = tr.optimisation()
    two = tr.optimisation(duration=50.0)
    n = one.t.size
    np.testing.assert_allclose(two.x[:n], one.x, atol=1e-15)
    np.testing.assert_allclose(two.x[n - 1 :], one.x, atol=1e-12)
    held = tr.optimisation(duration=30.0, repeat=True)
    assert np.all(held.x[n:] == held.x[0]) and not held.v[n:].any()
    with pytest.raises(TrajectoryError, match="25"):
        tr.optimisation(duration=10.0)


# ------------------------------------------------------------------ pulse
def test_pulse_levels_and_dwell(built: dict[str, tr.Trajectory]) -> None:
    traj = built["pulse"]
    amp, move, dwell = 0.05, 2.0, 1.5
    assert np.max(traj.x) == pytest.approx(amp, abs=1e-12)
    assert np.min(traj.x) == pytest.approx(-amp, abs=1e-12)
    # 11.3.1: the estimator does not update when v and a are zero -> dwell periods at rest
    at_rest = (np.abs(traj.v) < 1e-12) & (np.abs(traj.a) < 1e-12)
    assert at_rest.mean() > 0.3
    # held at +A during the first dwell after the first move
    k = (traj.t > dwell + move + 0.01) & (traj.t < dwell + move + dwell - 0.01)
    np.testing.assert_allclose(traj.x[k], amp, atol=1e-12)
    # peaks stay inside the optimisation trajectory envelope (8.1, app. B)
    assert np.max(np.abs(traj.v)) <= 0.15
    assert np.max(np.abs(traj.a)) <= 0.25


def test_pulse_too_short_raises() -> None:
    with pytest.raises(TrajectoryError, match="too short"):
        tr.pulse(duration=3.0)


# ------------------------------------------------------------------ sine
def test_sine_amplitude_and_frequency(built: dict[str, tr.Trajectory]) -> None:
    traj = built["sine"]
    # 11.3.2: "a 0.5 Hz sine-curve, with an amplitude of 35 mm"
    after = traj.t >= 2.0  # ramp-in lasts one period (2 s)
    assert np.max(np.abs(traj.x[after])) == pytest.approx(0.035, rel=1e-6)
    np.testing.assert_allclose(
        traj.x[after], 0.035 * np.sin(2 * math.pi * 0.5 * traj.t[after]), atol=1e-12
    )
    seg = traj.x[after][:-1]  # 18 s = 9 whole periods
    spec = np.abs(np.fft.rfft(seg))
    f = np.fft.rfftfreq(seg.size, traj.dt)
    assert f[np.argmax(spec)] == pytest.approx(0.5, abs=1e-9)


def test_sine_ramp_out_ends_at_rest() -> None:
    traj = tr.sine(duration=10.0, ramp_out=True)
    assert traj.x[-1] == pytest.approx(0.0, abs=1e-12)
    assert traj.v[-1] == pytest.approx(0.0, abs=1e-12)


# ------------------------------------------------------------------ mixed
def test_mixed_switches_from_5_to_10_hz(built: dict[str, tr.Trajectory]) -> None:
    traj = built["mixed"]
    # F.1.2: 0.5 Hz sine + faster sine; 5 Hz replaced with 10 Hz at 2 s
    # the large sine is the (ramped-in) 11.3.2 sine
    large = tr.sine(duration=traj.duration)
    fast, fast_v = traj.x - large.x, traj.v - large.v
    for lo, hi, f_expected in ((1.0, 1.9, 5.0), (2.1, 4.0, 10.0)):
        k = (traj.t >= lo) & (traj.t < hi)
        seg = fast[k] - fast[k].mean()
        spec = np.abs(np.fft.rfft(seg, n=8 * seg.size))
        f = np.fft.rfftfreq(8 * seg.size, traj.dt)
        assert f[np.argmax(spec)] == pytest.approx(f_expected, rel=0.05)
        # equal velocity amplitude of the fast sines, 10 mm/s (reconstruction choice)
        assert np.max(np.abs(fast_v[k])) == pytest.approx(0.01, rel=1e-3)


# ------------------------------------------------------------------ Trajectory API
def test_sample_interpolates_and_holds(built: dict[str, tr.Trajectory]) -> None:
    traj = built["sine"]
    x, v, a, j = traj.sample(3.0005)
    assert x == pytest.approx(0.5 * (traj.x[3000] + traj.x[3001]))
    assert v == pytest.approx(0.5 * (traj.v[3000] + traj.v[3001]))
    assert traj.sample(-1.0) == (traj.x[0], traj.v[0], traj.a[0], traj.j[0])
    assert traj.sample(1e6) == (traj.x[-1], traj.v[-1], traj.a[-1], traj.j[-1])
    assert all(isinstance(q, float) for q in traj.sample(1.0))


def test_trajectory_is_validated_and_read_only() -> None:
    z = np.zeros(3)
    with pytest.raises(TrajectoryError, match="'t'"):
        tr.Trajectory("bad", t=np.array([0.0, 1.0, 1.0]), x=z, v=z, a=z, j=z)
    with pytest.raises(TrajectoryError, match="'x'"):
        tr.Trajectory("bad", t=np.arange(3.0), x=np.array([0, np.nan, 0]), v=z, a=z, j=z)
    traj = tr.constant(1.0)
    with pytest.raises(ValueError):
        traj.x[0] = 1.0
    tr.validate(traj)


def test_check_within_stroke_raises() -> None:
    traj = tr.sine(duration=4.0, amplitude=0.035)
    tr.check_within_stroke(traj, -0.04, 0.04)
    with pytest.raises(TrajectoryError, match=r"upper limit.*mm") as exc:
        tr.check_within_stroke(traj, -0.04, 0.03)
    assert "5.00 mm" in str(exc.value)  # 35 mm peak vs 30 mm limit
    with pytest.raises(TrajectoryError, match="lower limit"):
        tr.check_within_stroke(tr.constant(1.0, x0=-0.25), -0.2, 0.2)
    with pytest.raises(TrajectoryError):
        tr.check_within_stroke(traj, 0.1, -0.1)


def test_make_dispatch_and_unknown_name() -> None:
    traj = tr.make("sine", duration=5.0, amplitude=0.02)
    assert traj.duration == pytest.approx(5.0)
    assert np.max(np.abs(traj.x)) == pytest.approx(0.02, rel=1e-6)
    assert tr.make("constant", duration=2.0, x0=0.1).x[-1] == pytest.approx(0.1)
    with pytest.raises(TrajectoryError) as exc:
        tr.make("square-wave")
    for valid in tr.TRAJECTORY_NAMES:
        assert valid in str(exc.value)
    with pytest.raises(TrajectoryError, match="bogus"):
        tr.make("pulse", bogus=1.0)


# ------------------------------------------------------------------ CSV
def test_csv_round_trip(tmp_path) -> None:
    traj = tr.pulse(duration=9.0)
    path = tmp_path / "pulse.csv"
    tr.to_csv(traj, path)
    back = tr.from_csv(path)
    assert back.name == "pulse"
    np.testing.assert_array_equal(back.t, traj.t)
    for col in ("x", "v", "a", "j"):
        np.testing.assert_allclose(getattr(back, col), getattr(traj, col), atol=1e-12)


def test_csv_position_only_is_resampled_with_derivatives(tmp_path) -> None:
    t = np.linspace(0.0, 4.0, 401)  # 10 ms source grid, resampled to 1 ms
    x = 0.035 * np.sin(2 * math.pi * 0.5 * t)
    path = tmp_path / "sine.csv"
    np.savetxt(path, np.column_stack([t, x]), delimiter=",", header="t,x", comments="")
    traj = tr.from_csv(path, name="mine")
    assert traj.name == "mine" and traj.dt == pytest.approx(DT)
    assert traj.duration == pytest.approx(4.0)
    w = 2 * math.pi * 0.5
    np.testing.assert_allclose(traj.x, 0.035 * np.sin(w * traj.t), atol=1e-9)
    np.testing.assert_allclose(traj.v, 0.035 * w * np.cos(w * traj.t), atol=1e-6)
    inner = (traj.t > 0.5) & (traj.t < 3.5)  # spline end conditions affect the ends
    np.testing.assert_allclose(traj.a[inner], -0.035 * w**2 * np.sin(w * traj.t[inner]), atol=1e-4)
    assert _rel_derivative_error(traj.x, traj.v, traj.dt) < 1e-3


@pytest.mark.parametrize(
    ("content", "column", "row"),
    [
        ("t,x\n0,0\n0.1,nan\n0.2,0\n", "'x'", "row 2"),
        ("t,x\n0,0\n0.1,0.01\ninf,0.02\n", "'t'", "row 3"),
        ("t,x\n0,0\n0.1,0.01\n0.1,0.02\n", "'t'", "row 3"),
        ("t,x\n0,0\n0.2,0.01\n0.1,0.02\n", "'t'", "row 3"),
        ("t,y\n0,0\n0.1,0.01\n", "'x'", None),
        ("x,v\n0,0\n0.1,0.01\n", "'t'", None),
        ("t,x\n0,0\n0.1,abc\n", "'x'", "row 2"),
    ],
    ids=["nan-x", "inf-t", "repeated-t", "decreasing-t", "missing-x", "missing-t", "text"],
)
def test_csv_invalid_names_column(tmp_path, content: str, column: str, row: str | None) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(content)
    with pytest.raises(TrajectoryError) as exc:
        tr.from_csv(path)
    msg = str(exc.value)
    assert column in msg
    if row is not None:
        assert row in msg


def test_csv_too_few_rows(tmp_path) -> None:
    path = tmp_path / "one.csv"
    path.write_text("t,x\n0,0\n")
    with pytest.raises(TrajectoryError, match="at least 2"):
        tr.from_csv(path)
