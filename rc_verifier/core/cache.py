"""Where rc_verifier keeps what it may reuse between processes: compiled kernels and transformation searches.

One place, so the kernel cache (core/compiled.py) and the transformation cache (core/dispersion.py)
cannot drift apart. Directory: ``$RC_VERIFIER_CACHE_DIR``, else ``$XDG_CACHE_HOME/rc_verifier``, else
``~/.cache/rc_verifier``. Nothing in it is a proof: a missing or stale entry only costs time.
"""

from __future__ import annotations

import os
from pathlib import Path

CACHE_ENV = "RC_VERIFIER_CACHE_DIR"


def cache_dir() -> Path:
    """The cache directory (not created here: writers create what they need)."""
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".cache"
    return base / "rc_verifier"
