"""Run OpenBLAS in the calling thread for the duration of a small computation.

Why.  The closed-loop fit's linear algebra is small -- tall matrices of a
few thousand rows and at most 38 columns, the 8 x N Hankel matrices of the
excitation check -- but OpenBLAS still splits such products and
factorizations over its threads, and every split waits for the other
threads.  On free cores that costs little; on a busy machine (the estimator
node next to the simulator, two fleet workers on two cores, anyone's other
jobs) every wait can be a scheduler time slice.  Measured on this 2-core
machine with a load average of 6 from other jobs, a warm-started refit of a
60-s window: 0.70 s with two BLAS threads, 0.15 s with one, the same CPU
work (one fifth of the two-thread CPU time was spent waiting).

Numbers.  A result can depend on the number of BLAS threads in the last
bits (OpenBLAS splits some reductions differently): measured on the
closed-loop fits, the covariance's SVD differs by about 1e-14 relative
between one and two threads, nothing else.  Inside :func:`single_threaded`
the result is the same on any number of cores.

How.  ``openblas_set_num_threads`` of every OpenBLAS library the process has
loaded (numpy's and scipy's wheels each bundle one, with prefixed symbol
names), found in ``/proc/self/maps`` -- what ``threadpoolctl`` does for
OpenBLAS, without the dependency.  Elsewhere (no ``/proc``, another BLAS)
:func:`single_threaded` changes nothing.
"""

from __future__ import annotations

import contextlib
import ctypes
import threading
from typing import List, Optional, Tuple

import numpy.linalg  # noqa: F401 -- loads numpy's OpenBLAS before the look-up
import scipy.linalg  # noqa: F401 -- and scipy's

__all__ = ['openblas_threads', 'single_threaded']

# (getter, setter) symbol names of OpenBLAS builds: plain, 64-bit integer
# interface, and the scipy-openblas builds that numpy's and scipy's wheels carry
_SYMBOLS = tuple((f'{prefix}openblas_get_num_threads{suffix}',
                  f'{prefix}openblas_set_num_threads{suffix}')
                 for prefix in ('', 'scipy_') for suffix in ('', '64_'))

_lock = threading.Lock()
_depth = 0
_saved: List[Tuple[object, object, int]] = []
_libraries: Optional[list] = None


def _loaded_openblas() -> list:
    """Return ``(get, set)`` functions of every loaded OpenBLAS library.

    Looked up once, at the first call (reading ``/proc/self/maps`` takes about
    a millisecond); numpy's and scipy's libraries are loaded by then (this
    module imports both).
    """
    global _libraries
    if _libraries is not None:
        return _libraries
    try:
        with open('/proc/self/maps') as maps:
            fields = [line.split(None, 5) for line in maps if 'openblas' in line.lower()]
    except OSError:
        fields = []
    found = []
    for path in sorted({f[5].strip() for f in fields if len(f) == 6}):
        try:
            library = ctypes.CDLL(path)
        except OSError:
            continue
        for get_name, set_name in _SYMBOLS:
            getter = getattr(library, get_name, None)
            setter = getattr(library, set_name, None)
            if getter is not None and setter is not None:
                getter.restype = ctypes.c_int
                setter.argtypes = [ctypes.c_int]
                found.append((getter, setter))
                break
    _libraries = found
    return found


def openblas_threads() -> List[int]:
    """Return the thread count of every loaded OpenBLAS library (empty: none found)."""
    with _lock:
        return [int(getter()) for getter, _ in _loaded_openblas()]


@contextlib.contextmanager
def single_threaded():
    """Run the enclosed block with one OpenBLAS thread, then restore the counts.

    Re-entrant, and shared by threads: the first block to enter sets one
    thread, the last to leave restores what was set before.  OpenBLAS's
    setting is per process, so other threads' BLAS calls run single-threaded
    meanwhile too.
    """
    global _depth
    with _lock:
        if _depth == 0:
            _saved.clear()
            for getter, setter in _loaded_openblas():
                count = int(getter())
                if count != 1:
                    setter(1)
                    _saved.append((getter, setter, count))
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                for _, setter, count in _saved:
                    setter(count)
                _saved.clear()
