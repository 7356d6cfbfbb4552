"""The default estimator preset (`robust`) follows the thesis's Coulomb faults.

Issue 10: "each fault <= 1.5x nominal". The thesis's Coulomb faults are steps of the
friction force of +-200-1000 N (ch. 11.3.2); table 8.3's rate limit theta_dot_M;3 = 640 N/s
(the `cutoff_4hz` preset) needs 1.25 s for an 800 N step, and on the pulse trajectory that lag
gave a 7.5 mm excursion after each step. The default raises the limit to 2560 N/s.
"""

import dataclasses

import hydraulic_ftc as hf
from hydraulic_ftc.control.settings import iarc_options


def _run(scenario, estimator=None, law=None, gains="robust"):
    opts = (iarc_options(gains=gains) if estimator is None
            else iarc_options(gains=gains, estimator=estimator))
    if law is not None:  # the law form (docs/iarc.md "Acceleration estimate")
        opts = dataclasses.replace(opts, settings=opts.settings.model_copy(
            update={"acceleration_estimate": law}))
    return hf.simulate(controller="iarc", scenario=scenario, trajectory="pulse",
                       iarc=opts).summary()


def test_default_estimator_follows_the_coulomb_steps_on_the_pulse():
    nominal = _run("nominal")["rms_position_error_mm"]
    new = _run("coulomb_steps")
    old = _run("coulomb_steps", "cutoff_4hz")
    assert new["rms_position_error_mm"] <= 1.5 * nominal  # the figure
    assert new["max_position_error_mm"] < 0.5
    # the previous preset misses the figure ...
    assert old["rms_position_error_mm"] > 1.5 * nominal
    # ... and with the gains and law form under which the preset was chosen (robust_model,
    # the thesis's (7.44)) gives the 7.5 mm excursions this change removed (can fail)
    nominal_m = _run("nominal", law="model", gains="robust_model")["rms_position_error_mm"]
    new_m = _run("coulomb_steps", law="model", gains="robust_model")
    old_m = _run("coulomb_steps", "cutoff_4hz", law="model", gains="robust_model")
    assert new_m["rms_position_error_mm"] <= 1.5 * nominal_m
    assert old_m["max_position_error_mm"] > 5.0
    assert old_m["rms_position_error_mm"] > 3 * nominal_m


def test_without_a_friction_change_little_changes():
    # measured: nominal pulse 0.0594 -> 0.0589 mm (the limit binds only in the start transient).
    # The default's second change, the leakage estimation (tests/test_estimator_leakage.py),
    # is taken back here so that only the rate limit differs from cutoff_4hz, and so is the
    # fourth, the flow-gain estimate (tests/test_flow_gain_estimate.py).
    from hydraulic_ftc.config.presets import estimator_preset

    c4 = estimator_preset("cutoff_4hz")
    rate_only = estimator_preset("robust").model_copy(update={
        "flow_velocity_gate_mm_s": None, "estimator2": c4.estimator2, "estimator3": c4.estimator3,
        "flow_gain": None})
    a = _run("nominal", rate_only)["rms_position_error_mm"]
    b = _run("nominal", "cutoff_4hz")["rms_position_error_mm"]
    assert abs(a - b) <= 0.05 * b
