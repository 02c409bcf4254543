"""Numba settings in one place: every kernel in faithpilot is compiled with these options."""

import os

import numba

# faithpilot/__init__.py set NUMBA_CACHE_DIR; a process that imported numba before faithpilot read it unset.
numba.config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]

# cache=True: a second process start loads the machine code from the cache directory (faithpilot.numba_cache_dir)
# instead of recompiling.
# nogil=True: the DVS reader thread and the asyncio loop keep running while a kernel computes.
JIT_OPTIONS = {"cache": True, "nogil": True, "fastmath": False}


def njit(fn=None, **overrides):
    """`numba.njit` with the project's options; usable bare (`@njit`) or with overrides."""
    options = {**JIT_OPTIONS, **overrides}
    if fn is None:
        return lambda f: numba.njit(**options)(f)
    return numba.njit(**options)(fn)
