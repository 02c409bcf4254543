"""faithpilot: event-camera obstacle avoidance for a small quadrotor (the FAITH method)."""

import os
from pathlib import Path

__version__ = "0.1.0"


def numba_cache_dir() -> str:
    """Where numba keeps the compiled kernels: $NUMBA_CACHE_DIR when set (the systemd unit sets it), else
    $XDG_CACHE_HOME/faithpilot/numba, else ~/.cache/faithpilot/numba.

    Never beside the sources: numba's default, a `__pycache__` inside the installed package, holds files pip did
    not install, so uninstalling leaves the package folder behind, and a later `pip install -e` is shadowed by it."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return os.environ["NUMBA_CACHE_DIR"]
    cache_home = os.environ.get("XDG_CACHE_HOME", "")
    if not os.path.isabs(cache_home):  # the XDG spec: a relative path is invalid and ignored
        cache_home = str(Path.home() / ".cache")
    return os.path.join(cache_home, "faithpilot", "numba")


# Before any kernel module imports numba, which reads the variable at import and again at every compile.
os.environ["NUMBA_CACHE_DIR"] = numba_cache_dir()
