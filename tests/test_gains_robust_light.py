"""The `robust_light` gain preset (not the default): robust GA with light real inertias.

docs/robustness.md "What is still open before the schedule": the `robust` gains without
their mass schedule (fixed gains, as the GA made them) limit-cycle at 15-19 Hz with a real
1-2 t inertia (measured 2.70 mm at 1.5 t, valve saturated 39 %). `robust_light`
was tuned with tuning.problems.LIGHT_LOAD_CONDITIONS (25 kg, 1.5 t, 3 t, noise seeds 109-111,
the optimisation trajectory); judged here on the sine and seed 31, which it did not see.
"""

import numpy as np
import pytest

import hydraulic_ftc as hf
from hydraulic_ftc.config.iarc import load_gains
from hydraulic_ftc.config.scenario import load_scenario
from hydraulic_ftc.control.settings import iarc_options


def _real_inertia(mass_kg: float, gains: str, seconds: float = 12.0):
    sc = load_scenario("no_mass_emulation").model_copy(update={"load_mode": "ideal",
                                                               "seed": 31})
    sig = sc.signals.model_copy(update={"emulated_mass_kg": sc.signals.emulated_mass_kg
                                        .model_copy(update={"value": mass_kg})})
    sc = sc.model_copy(update={"signals": sig})
    r = hf.simulate(trajectory="sine", duration=seconds, controller="iarc", scenario=sc,
                    iarc=iarc_options(gains=gains))
    late = r["t"] > 6.0
    e = (r["x_ref"] - r["x"])[late]
    return 1e3 * float(np.sqrt(np.mean(e ** 2))), float(np.mean(np.abs(r["u_t"][late]) > 0.99))


def test_the_preset_is_the_law_form_it_was_tuned_for():
    g = load_gains("robust_light")
    assert g.acceleration_estimate == "none"
    assert g.name == "robust_light"
    opt = iarc_options(gains="robust_light")
    assert opt.settings.gains == g


@pytest.mark.parametrize("mass_kg", [1500.0, 25.0])
def test_a_light_real_inertia_is_tracked_without_a_limit_cycle(mass_kg):
    # measured on 30 s runs after 10 s: 0.034 mm at 1.5 t, 0.057 mm with the bench alone
    rms, sat = _real_inertia(mass_kg, "robust_light")
    assert rms < 0.15 and sat < 0.01
