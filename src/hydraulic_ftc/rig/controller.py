"""The runtime's one door to the controller: the controller API (docs/controller_api.md).

The loop calls :func:`hydraulic_ftc.control.dispatch.control_step` (controller +
supervisor, compiled eagerly with its fixed float64 signature), the very function the
simulator kernel and the scipy reference path call once per sample::

    step(ctrl_id, cp, sp, cs, cw, ss, y, r, u_profile_k, csched_k, dt, u_cmd, u_app, diag)

The controller's arrays come from :func:`hydraulic_ftc.sim.simulate.prepare` (which builds
them with :func:`hydraulic_ftc.control.api.build`), so the runtime's IARC is bit for bit the
simulator's; the supervisor parameters ``sp`` come from the runtime's limits and the bench's
channel ranges (:func:`hydraulic_ftc.rig.checks.supervisor_settings`), its state ``ss`` is
the runtime's one error latch. No control maths here. ``STATE_LAYOUT`` names the parts of
``cs`` that are recorded (offsets from the controller's declarative state layout).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hydraulic_ftc.config.presets import DEFAULT_ESTIMATOR
from hydraulic_ftc.control import iarc_controller as ic
from hydraulic_ftc.control import supervisor as sv
from hydraulic_ftc.control.dispatch import CTRL_IARC, control_step, controller_pause_estimation

step = control_step  # compiled (fixed signature); with sv.supervise/trip/reset all of control/
supervise = sv.supervise
pause_estimation = controller_pause_estimation  # compiled; no effect but on the IARC

# (name, offset in cs, size, unit) of the recorded controller state
STATE_LAYOUT = (
    ("in_filter", ic.STATE.offset("in_filt"), 6, "-"),  # x, v, p1, p2, ps, pt low-pass
    ("ref_filter", ic.STATE.offset("ref_filt"), 4, "-"),
    ("theta_hat", ic.STATE.offset("theta"), 7, "SI"),
    ("dtheta_hat", ic.STATE.offset("dtheta"), 7, "SI/s"),
    ("flow_gain_hat", ic.STATE.offset("kappa"), 1, "-"),
    ("u_prev", ic.STATE.offset("u_prev"), 2, "-"),
    ("force_ctrl", ic.STATE.offset("load_z"), ic.N_LOAD - 1, "-"),
    ("initialised", ic.STATE.offset("initialised"), 1, "-"),
    ("est_pause", ic.STATE.offset("est_pause"), 1, "s"),
)


def state_columns() -> list[tuple[str, int, str]]:
    """(column name, index in cs, unit) for every recorded state value."""
    out = []
    for name, off, size, unit in STATE_LAYOUT:
        for i in range(size):
            out.append((f"cs_{name}_{i}" if size > 1 else f"cs_{name}", off + i, unit))
    return out


DIAG_COLUMNS = tuple(ic.DIAG_NAMES)  # (name, unit) of the controller's diagnostics


@dataclass
class RigController:
    """What the loop needs of one controller configuration (arrays, SI)."""

    ctrl_id: int
    cp: np.ndarray  # controller parameters (params.param_layout)
    cs0: np.ndarray  # initial controller state (params.state_layout)
    cw0: np.ndarray  # controller scratch (params.scratch_layout; never state)
    ref: np.ndarray  # (n, 4) x, v, a, jerk of the trajectory
    csched: np.ndarray  # (n, N_CSCHED) controller schedule on the same grid
    dt: float
    meta: dict = field(default_factory=dict)

    @property
    def n_diag(self) -> int:
        return ic.N_DIAG

    def fresh_state(self) -> np.ndarray:
        return self.cs0.copy()

    def fresh_scratch(self) -> np.ndarray:
        return self.cw0.copy()


@dataclass(frozen=True)
class ControllerChoice:
    """The operator's selection (validated by the same loaders as ``hftc simulate``)."""

    scenario: str = "nominal"
    trajectory: str | None = None  # None: the scenario's
    duration_s: float | None = None  # None: the scenario's
    gains: str = "robust"  # the campaign default (issue 10 item 2)
    estimator: str = DEFAULT_ESTIMATOR
    ranges: str = "table_9_1"
    load_mode: str | None = None
    force_controller: str = "thesis"


def build(bench, choice: ControllerChoice) -> RigController:
    """Build the IARC for the runtime from the controller's bench file and the choice."""
    from hydraulic_ftc import trajectories as tr
    from hydraulic_ftc.analysis.campaign import CampaignOptions, iarc_options
    from hydraulic_ftc.config.scenario import load_scenario
    from hydraulic_ftc.errors import ConfigError
    from hydraulic_ftc.sim.simulate import prepare

    sc = load_scenario(choice.scenario)
    if choice.load_mode is not None:
        if choice.load_mode not in ("force_controller", "ideal"):
            raise ConfigError("load_mode must be force_controller or ideal")
        sc = sc.model_copy(update={"load_mode": choice.load_mode})
    traj = choice.trajectory
    if traj is not None and traj.lower().endswith(".csv"):
        if choice.duration_s is not None:
            raise ConfigError("duration cannot be combined with a CSV trajectory")
        traj = tr.from_csv(traj, dt=1.0 / bench.sensors.sample_rate_hz)
    opts = iarc_options(CampaignOptions(gains=choice.gains, estimator=choice.estimator,
                                        ranges=choice.ranges,
                                        force_controller=choice.force_controller))
    prep = prepare(bench, traj, choice.duration_s, "iarc", noise=False, scenario=sc, iarc=opts)
    meta = dict(prep.meta)
    meta.pop("noise", None)
    meta.pop("plant_substeps", None)
    meta["choice"] = choice.__dict__
    return RigController(ctrl_id=CTRL_IARC, cp=prep.cp, cs0=prep.cs, cw0=prep.cw, ref=prep.ref,
                         csched=prep.csched, dt=prep.dt, meta=meta)
