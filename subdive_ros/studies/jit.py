"""
numba, where it imports: ``jit`` compiles a function to machine code, cached on disk.

``cache=True`` keeps the machine code beside the module (``__pycache__``), or in the
user's cache directory where that is read-only, so a process loads it in a fraction of
a second instead of compiling it (seconds). Without numba ``AVAILABLE`` is false,
``MISSING`` says why, and the callers fly or plan with numpy instead, with a warning.
"""

import warnings

try:
    import numba
except ImportError as error:
    numba, MISSING = None, f'{type(error).__name__}: {error}'
else:
    MISSING = None
AVAILABLE = numba is not None


def jit(function):
    """Return ``function`` compiled by numba (``nogil``, cached), or as it is without numba."""
    if numba is None:
        return function
    return numba.njit(cache=True, nogil=True, error_model='numpy')(function)


def warn_missing(instead):
    """Warn (``RuntimeWarning``) that numba is missing and ``instead`` is used."""
    warnings.warn(f'WARN: numba does not import ({MISSING}): {instead}', RuntimeWarning,
                  stacklevel=3)
