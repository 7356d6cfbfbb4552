"""Backward-compatible names; the controller is built by :mod:`hydraulic_ftc.control.api`."""

from hydraulic_ftc.config.presets import iarc_settings
from hydraulic_ftc.control.api import describe
from hydraulic_ftc.control.settings import IarcOptions

__all__ = ["IarcOptions", "describe", "iarc_settings"]
