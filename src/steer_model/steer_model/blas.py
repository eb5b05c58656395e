"""Run the BLAS in the calling thread for the duration of a small computation.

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

How.  :mod:`threadpoolctl` finds the BLAS libraries the process has loaded
(numpy's and scipy's wheels each bundle an OpenBLAS) and sets their thread
counts; this module adds only what it does not do: re-entrant blocks shared
by threads (the limit is per process), restored when the last one leaves.
"""

from __future__ import annotations

import contextlib
import threading
from typing import List, Optional

import numpy.linalg  # noqa: F401 -- loads numpy's OpenBLAS before the look-up
import scipy.linalg  # noqa: F401 -- and scipy's
from threadpoolctl import ThreadpoolController

__all__ = ['openblas_threads', 'single_threaded']

_lock = threading.Lock()
_depth = 0
_limiter = None
_controller: Optional[ThreadpoolController] = None


def _blas() -> ThreadpoolController:
    """Return the controller of the loaded BLAS libraries (looked up once, ~1 ms)."""
    global _controller
    if _controller is None:
        _controller = ThreadpoolController().select(user_api='blas')
    return _controller


def openblas_threads() -> List[int]:
    """Return the thread count of every loaded BLAS library (empty: none found)."""
    with _lock:
        return [int(library.num_threads) for library in _blas().lib_controllers]


@contextlib.contextmanager
def single_threaded():
    """Run the enclosed block with one BLAS thread, then restore the counts.

    Re-entrant, and shared by threads: the first block to enter sets one
    thread, the last to leave restores what was set before.  The BLAS
    setting is per process, so other threads' BLAS calls run single-threaded
    meanwhile too.
    """
    global _depth, _limiter
    with _lock:
        if _depth == 0:
            _limiter = _blas().limit(limits=1)
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                _limiter.restore_original_limits()
                _limiter = None
