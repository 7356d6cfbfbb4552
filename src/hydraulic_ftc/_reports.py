"""The registry of report functions that :class:`hydraulic_ftc.sim.result.Result` uses by
default (summary, figure). Nothing here imports anything: ``sim`` reads the registry, the
package's ``__init__`` (the composition root) fills it with functions of ``analysis`` that
import their module only when called, so ``sim`` stays below ``analysis`` and importing the
package costs nothing.
"""

from __future__ import annotations

from collections.abc import Callable

REPORTS: dict[str, Callable | None] = {"summary": None, "plot": None}
