"""Compile the numba kernels into the on-disk cache once, at install time.

``make`` runs ``python -m hydraulic_ftc.warmup`` right after installing, so the first
``hftc simulate`` a user types loads the compiled kernels instead of compiling them (issue
24, "Start-up": the first `hftc simulate` on a fresh clone took 36 s). The cache folder is
keyed by a hash of the package's source (:mod:`hydraulic_ftc._numba_cache`), so an edited
tree compiles again on its first run, as before.
"""

from __future__ import annotations

import sys
import time


def main() -> int:
    t0 = time.perf_counter()
    import hydraulic_ftc as hf

    # the kernel dispatches on the controller id at run time: one short run per controller
    # family compiles the closed loop, the controller steps and the sensor model
    hf.simulate(trajectory="constant", duration=0.05, controller="baseline", noise=True)
    hf.simulate(scenario="nominal", trajectory="constant", duration=0.05, controller="iarc",
                noise=True)
    print(f"hydraulic_ftc: numba kernels compiled into {hf._numba_cache.CACHE_DIR} "
          f"({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
