"""numba's cache for the tests, keyed by the sources it was compiled from.

numba checks only the file that defines a cached function: a kernel whose callee
in another file changed (``batch._run_one`` calling ``integrator``, ``model``)
keeps its old machine code (the numba docs, Notes on Caching: "Cache
invalidation fails to recognize changes in symbols defined in a different
file"). A run of the working tree after an edit could test code that is no
longer there. Here the cache lives in ``build/numba-cache/<digest>``, the digest
of every source file of both packages: any edit starts a clean cache. The newest
three are kept. An installed package is not affected (pip writes every file
anew); a ``NUMBA_CACHE_DIR`` already set, or ``NUMBA_DISABLE_JIT=1`` (the mutation
runs), is left alone.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from ehydraulic_control.tools.warm import PACKAGES, STAMP, sources_digest

__all__ = ["configure", "source_digest"]

KEEP = 3


def source_digest(root: Path) -> str:
    """The packages' sources' digest (:func:`tools.warm.sources_digest`), 16 hex digits."""
    return sources_digest([root / package for package in PACKAGES])[:16]


def configure(root: Path) -> Path | None:
    """Point NUMBA_CACHE_DIR (for this process and the ones it starts) at the cache of
    these sources; None when left alone. Call before numba is imported."""
    if "NUMBA_CACHE_DIR" in os.environ or os.environ.get("NUMBA_DISABLE_JIT") == "1":
        return None
    base = root / "build" / "numba-cache"
    digest = sources_digest([root / package for package in PACKAGES])
    target = base / digest[:16]
    try:
        target.mkdir(parents=True, exist_ok=True)
        # its sources named as the warm-up names them, so that a test of the warm-up
        # (tools.warm.fresh_cache) finds the cache current and keeps it
        (target / STAMP).write_text(digest + "\n")
        os.utime(target)  # the newest
        old = sorted((d for d in base.iterdir() if d.is_dir() and d != target),
                     key=lambda d: d.stat().st_mtime)
    except OSError:  # a read-only tree: numba's own cache, as before
        return None
    for stale in old[:max(0, len(old) - (KEEP - 1))]:
        shutil.rmtree(stale, ignore_errors=True)
    os.environ["NUMBA_CACHE_DIR"] = str(target)
    return target
