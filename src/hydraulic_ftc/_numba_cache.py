"""Point numba's on-disk cache at a folder keyed by a hash of this package's source.

numba's ``cache=True`` invalidates a cached function only when *its own* file changes, not
when a function it calls (and inlines) changes in another file. Keying the cache folder by
the whole package's source makes any edit start from a clean cache, so a stale compiled
kernel can never run. Set ``HFTC_NUMBA_CACHE_DIR`` to choose the parent folder.
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path


def _source_hash() -> str:
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def configure() -> Path:
    base = Path(
        os.environ.get("HFTC_NUMBA_CACHE_DIR", Path.home() / ".cache" / "hydraulic_ftc" / "numba")
    )
    path = base / _source_hash()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:  # read-only home: fall back to numba's default (__pycache__)
        return Path()
    os.environ["NUMBA_CACHE_DIR"] = str(path)  # read by numba when it is first imported
    if "numba" in sys.modules:  # imported before this package: tell it directly
        import numba.core.config as nconf

        nconf.CACHE_DIR = str(path)
    return path


CACHE_DIR = configure()
