"""The paper's scheme, its step maths compiled with numba: plant (1), filter (6), RBF networks, observer
(10)/(44), backstepping (30)/(51), evaluation (40), the design conditions and the offline sampled-data loop."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numba


def _kernel_cache_dir() -> str:
    """Where the compiled kernels are cached (cache=True), keyed on the sources of the whole scheme:
    numba re-compiles a cached function when its own file changes, not when a kernel it calls from
    another module does, so a cache entry is only ever used with the sources it was compiled from."""
    here = Path(__file__).resolve().parent
    digest = hashlib.sha256(b"".join(p.read_bytes() for p in sorted(here.glob("*.py")))).hexdigest()[:16]
    base = numba.config.CACHE_DIR or (here / "__pycache__" if os.access(here, os.W_OK)
                                      else Path.home() / ".cache" / "ftc_core")
    return str(Path(base) / f"numba-{digest}")


numba.config.CACHE_DIR = _kernel_cache_dir()
