"""Typed settings of the IARC's state observer (velocity without a velocity sensor, issue 13).

The observer (:mod:`hydraulic_ftc.control.state_observer`) is a steady-state Kalman filter on
the mechanical equation (5.1) with the IARC's mass and friction (7.77): ``theta1 x'' = A1 p1
- A2 p2 - (F_load - m_emu a_ref) - theta2 x' + d`` with a random-walk lumped force ``d``
(Coulomb friction, D1n, mass error). What it feeds to the law when the velocity is not
measured (``kind``):

* ``kalman``: its own position and velocity estimates;
* ``thesis_rig``: the thesis's ch. 12.1 rig pipeline instead (velocity as the derivative of
  the 1 Hz filtered position for the law; derivative of the position through a 5 Hz
  first-order filter for the estimator, whose 3rd-order filter is set to 15 Hz), together
  with the pipeline's filter overrides below.

Which of them runs is decided by the controller's bench: ``[sensors] velocity_sensor =
false`` makes the controller use the observer; with a velocity sensor the observer still
runs, watches the sensor (non-finite, frozen or dead) and takes over if it fails.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, Field

from hydraulic_ftc.config.bench import STRICT
from hydraulic_ftc.config.loader import DATA_DIR, load_model

PRESETS_DIR = DATA_DIR / "presets"
DEFAULT_OBSERVER = "kalman"


class ObserverSettings(BaseModel):
    model_config = STRICT

    kind: Literal["kalman", "thesis_rig"] = Field(
        default="kalman", description="what replaces the velocity when it is not measured")
    mass_source: Literal["initial_estimate", "theta1_hat"] = Field(
        default="initial_estimate",
        description="mass of the filter's model: the controller's initial theta1 (fixed), or "
                    "the IARC's theta1_hat of each sample (gain-scheduled over theta1's range)")
    mass_kg: float | None = Field(
        default=None, gt=0, le=1e6,
        description="fixed mass of the filter's model [kg]; overrides mass_source")
    viscous_ns_m: float | None = Field(
        default=None, ge=0, le=1e7,
        description="viscous friction of the model [Ns/m]; None: the initial theta2")
    disturbance_walk_n_sqrt_s: float = Field(
        default=316.0, gt=0, le=1e7,
        description="random-walk intensity of the lumped force d [N/sqrt(s)]; tuned")
    force_sigma_n: float | None = Field(
        default=None, gt=0, le=1e7,
        description="noise of A1 p1 - A2 p2 per sample [N]; None: from the bench's pressure "
                    "sigma")
    position_sigma_mm: float | None = Field(
        default=None, gt=0, le=100,
        description="position noise [mm]; None: the bench's (floored at 1e-3 mm)")
    load_force_input: bool = Field(
        default=True, description="F also takes the load cylinder's measured force less the "
                                  "emulated inertia m_emu a_ref (B.2)")
    position_from_estimate: bool = Field(
        default=False, description="without velocity: the law also gets the filtered position")
    detect_failure: bool = Field(
        default=True, description="with a velocity sensor: switch to the estimate when it "
                                  "fails (non-finite, frozen or dead while the rod moves)")
    moving_threshold_mm_s: float = Field(
        default=10.0, gt=0, le=1e5,
        description="|v_hat| above which a repeated or zero reading is suspect [mm/s]")
    suspect_samples: int = Field(
        default=3, ge=1, le=10000,
        description="consecutive suspect samples that declare the sensor failed (latched)")
    # ch. 12.1 rig pipeline (kind = "thesis_rig"): overrides of the IARC / estimator filters
    law_input_filter_hz: float | None = Field(
        default=None, ge=0, description="IARC x/v input filter [Hz] (None: unchanged)")
    law_pressure_filter_hz: float | None = Field(
        default=None, ge=0, description="IARC pressure input filter [Hz] (None: unchanged)")
    estimator_cutoff_hz: float | None = Field(
        default=None, gt=0, description="ch. 7.2 estimator filter cut-off [Hz] (None: "
                                        "the estimator preset's)")
    estimator_velocity_filter_hz: float = Field(
        default=5.0, gt=0, description="first-order filter on the differentiated position "
                                       "for the estimator [Hz] (ch. 12.1)")
    thesis_reference: str = ""


def observer_path(name_or_path: str | Path) -> Path:
    from hydraulic_ftc.config.loader import is_path

    if is_path(name_or_path):
        return Path(name_or_path)
    return PRESETS_DIR / f"observer_{name_or_path}.toml"


def load_observer(name_or_path: str | Path | ObserverSettings | None = None) -> ObserverSettings:
    """Observer settings from a preset name (``kalman``, ``thesis_rig``), a file or an object.

    Raises
    ------
    hydraulic_ftc.errors.ConfigError
        Unknown preset, or naming each offending field.
    """
    from hydraulic_ftc.errors import ConfigError

    if isinstance(name_or_path, ObserverSettings):
        return name_or_path
    path = observer_path(DEFAULT_OBSERVER if name_or_path is None else name_or_path)
    if not path.is_file():
        shipped = sorted(f.stem[len("observer_"):] for f in PRESETS_DIR.glob("observer_*.toml"))
        raise ConfigError(f"observer preset {str(name_or_path)!r} not found (no file {path}); "
                          f"shipped: {', '.join(shipped)}")
    return load_model(ObserverSettings, path)
