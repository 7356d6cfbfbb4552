"""Engineering units -> SI: the one place for the conversion factors (issue 21).

The code is SI inside; configs, plots and reports speak bar, L/min, mm, ms. Each factor is
written as the literal the modules used before it lived here (``MM2 = 1e-6``, not
``MM**2``), so that ``x * MM2`` gives the same bits as the old ``x * 1e-6``. The ``PER_``
factors go the other way (SI -> display) and are the literals used for that, e.g.
``PER_L_MIN = 6e4`` (not ``1 / L_MIN``, which differs in the last bit).

This module imports nothing: the CLI may use it without loading numpy or pydantic.
"""

BAR = 1e5  # Pa per bar
MM = 1e-3  # m per mm (also m/s per mm/s)
MM2 = 1e-6  # m2 per mm2
LITRE = 1e-3  # m3 per litre
L_MIN = 1e-3 / 60.0  # m3/s per L/min
MS = 1e-3  # s per ms

PER_BAR = 1e-5  # bar per Pa
PER_MM = 1e3  # mm per m
PER_L_MIN = 6e4  # L/min per m3/s
