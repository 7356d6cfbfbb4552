"""Linear analysis of the bench (thesis app. A): the Jacobian models, natural frequencies,
frequency responses. The code lives in :mod:`hydraulic_ftc.design.linear`, below both the
force-controller design (app. B, which needs the Jacobian) and the analysis tools; this
module is its name for the analysis side and re-exports every name of it.
"""

from hydraulic_ftc.design import linear as _impl
from hydraulic_ftc.design.linear import *  # noqa: F403


def __getattr__(name: str):  # private helpers too (tests, linear_report)
    return getattr(_impl, name)
