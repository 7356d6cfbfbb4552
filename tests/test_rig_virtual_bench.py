"""The virtual bench is the simulator's plant: stepped synchronously it equals the kernel."""

import numpy as np
import pytest

from hydraulic_ftc.analysis.campaign import CampaignOptions, iarc_options
from hydraulic_ftc.errors import ConfigError
from hydraulic_ftc.physics import indices as ix
from hydraulic_ftc.rig.virtual_bench import (
    VirtualPlant,
    scenario_plant_schedule,
    validate_faults,
)
from hydraulic_ftc.sensors import make_noise
from hydraulic_ftc.sim import record as rc
from hydraulic_ftc.sim.simulate import prepare, run_prepared


@pytest.fixture(scope="module")
def kernel_run():
    prep = prepare(controller="iarc", scenario="leakage", duration=6.0,
                   iarc=iarc_options(CampaignOptions()))
    return prep, run_prepared(prep)


def test_synchronous_bench_equals_kernel_bit_for_bit(kernel_run):
    """Same applied commands, noise and schedule: every state and measurement identical."""
    prep, res = kernel_run
    plant = VirtualPlant(prep.bench, seed=prep.meta["seed"], noise=True, x0=prep.traj.x[0])
    sched = scenario_plant_schedule(prep.bench, "leakage", 6.0, plant.dt)
    np.testing.assert_array_equal(sched, prep.sched)  # the simulator's own profiles
    assert plant.n_sub == prep.n_sub
    d = res.data
    n = d.shape[0]
    for k in range(n):
        assert np.array_equal(plant.s, d[k, rc.C_STATE:rc.C_STATE + ix.N_STATE]), k
        plant.sched[:] = sched[k]
        y = plant.tick(d[k, rc.C_U], d[k, rc.C_U + 1], noise_k=prep.noise[k])
        assert np.array_equal(y, d[k, rc.C_MEAS:rc.C_MEAS + ix.N_MEAS]), k
    # the leak opened within the window, so the schedule playback mattered
    assert abs(d[-1, rc.C_QLEAK]) > 1e-6


def test_noise_stream_is_the_simulators(kernel_run):
    prep, _ = kernel_run
    plant = VirtualPlant(prep.bench, seed=5, noise=True, noise_block=1000)
    ref = make_noise(plant.sigma, 2500, 5)
    got = np.array([plant.next_noise().copy() for _ in range(2500)])
    np.testing.assert_array_equal(got, ref)


def test_channel_map_round_trip(kernel_run):
    prep, _ = kernel_run
    plant = VirtualPlant(prep.bench, noise=False)
    plant.tick(0.0, 0.0)
    raw = plant.raw_from_si().copy()
    assert np.all(np.abs(raw) <= 10.0)
    np.testing.assert_allclose(raw * plant.gain + plant.offset, plant.y, rtol=1e-15, atol=1e-9)


def test_fault_validation_names_field():
    cols = validate_faults({"internal_leak_mm2": 2.0, "supply_pressure_bar": 150})
    assert cols == {ix.S_ALI: 2.0e-6, ix.S_PS: 150e5}
    with pytest.raises(ConfigError, match="air_ratio"):
        validate_faults({"air_ratio": 0.5})
    with pytest.raises(ConfigError, match="leak_typo"):
        validate_faults({"leak_typo": 1.0})
