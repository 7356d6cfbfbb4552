"""The defaults every driver shares (simulate, campaign, robustness, rig, panel): plain
constants, importable without loading any model (the CLI builds its help from them)."""

# The defaults of every driver (simulate, campaign, robustness, rig, panel). Tuning keeps the
# estimator the shipped gains were tuned with (cutoff_4hz; tuning/problems.py).
DEFAULT_GAINS = "robust"
DEFAULT_ESTIMATOR = "robust"  # cutoff_4hz with a faster Coulomb estimate (issue 10)
DEFAULT_RANGES = "table_9_1"
# The IARC's x / v input low-pass, the thesis's 15 Hz (ch. 11.2). 20 Hz measured better with a
# velocity sensor (campaign nominal sine 0.157 -> 0.131 mm, every fault lower; 1000-draw
# mismatch study p95 0.495 -> 0.481 mm, zero failures) but worse without one (the observer
# was tuned at 15 Hz: no_mass_emulation pulse 0.655 -> 1.107 mm), so it is not the default
# yet; docs/tuning.md "Input filter".
DEFAULT_INPUT_FILTER_HZ = 15.0

#: Names of the built-in reference trajectories (trajectories.make builds them; a scenario
#: names one). Here, below both, so that config does not import trajectories.
TRAJECTORY_NAMES: tuple[str, ...] = ("optimisation", "pulse", "sine", "mixed", "constant")
