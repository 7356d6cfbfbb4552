"""Offline design (Python): operating points, the force-controller design, controller settings.

:func:`controller_settings` is the one call that turns a bench and options into the typed
:class:`~hydraulic_ftc.control.api.ControllerSettings` that :func:`control.api.build` reads:
it adds what needs a solver (the load-valve feed-forward gain from an operating point,
cached per bench). ``control`` never imports this package.
"""

from __future__ import annotations

from hydraulic_ftc.config import Bench, load_bench
from hydraulic_ftc.control.api import ControllerSettings
from hydraulic_ftc.control.baseline import BaselineGains
from hydraulic_ftc.control.settings import IarcOptions
from hydraulic_ftc.control.supervisor import SupervisorSettings

__all__ = ["controller_settings", "velocity_feedforward_gain"]


def velocity_feedforward_gain(bench: Bench, v0: float = 0.03) -> float:
    """Load-valve opening per rod velocity [1/(m/s)] (app. B); cached per bench."""
    from hydraulic_ftc.design.force import velocity_feedforward_gain as _ff

    return _ff(bench, v0)


def controller_settings(bench: Bench | None = None, kind: str = "baseline",
                        iarc: IarcOptions | None = None, baseline: BaselineGains | None = None,
                        supervisor: SupervisorSettings | None = None) -> ControllerSettings:
    """Typed controller settings for ``bench`` (the controller's model), design included."""
    bench = bench if bench is not None else load_bench()
    k_ff = velocity_feedforward_gain(bench) if kind == "iarc" else None
    return ControllerSettings(kind=kind, bench=bench, iarc=iarc, baseline=baseline,
                              supervisor=supervisor or SupervisorSettings(),
                              load_feedforward_gain=k_ff)
