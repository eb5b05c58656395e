"""OpenMP's idle threads sleep instead of spinning (set before any numba kernel runs).

Why.  The compiled kernels with ``parallel=True`` (the batched simulations,
the LPV regressors) run on numba's OpenMP threading layer.  GNU OpenMP's
threads, once started, *spin* between parallel regions for a while (the
default wait policy) before they sleep -- and the fits call serial kernels,
numpy and LAPACK in the main thread between the parallel batches, so the
spinning thread takes a core from the main thread and burns CPU that the
process is charged for.  Measured on this 2-core machine (other jobs
running) with the default closed-loop fit of a 60 s window at a changing
speed: 1.6 s CPU spinning allowed, 0.62 s with ``OMP_WAIT_POLICY=PASSIVE``
(the same numbers); a serial kernel of 1,500 samples took 8 ms instead of
0.03 ms while an idle OpenMP thread spun next to it.  Passive threads cost a
futex wake-up (microseconds) per parallel region, and the regions here take
milliseconds.

How.  GNU OpenMP reads ``OMP_WAIT_POLICY`` when it is loaded, which numba
does at the first parallel kernel call; this module (imported first by
:mod:`steer_model`) sets it to ``PASSIVE`` unless the environment already
says otherwise (a user's choice is kept).
"""

from __future__ import annotations

import os

__all__ = ['WAIT_POLICY_VARIABLE', 'DEFAULT_WAIT_POLICY', 'wait_policy']

#: The environment variable of OpenMP's wait policy.
WAIT_POLICY_VARIABLE = 'OMP_WAIT_POLICY'
#: What :mod:`steer_model` sets when the environment does not say.
DEFAULT_WAIT_POLICY = 'PASSIVE'

os.environ.setdefault(WAIT_POLICY_VARIABLE, DEFAULT_WAIT_POLICY)


def wait_policy() -> str:
    """Return the wait policy OpenMP will use in this process (``PASSIVE`` unless set)."""
    return os.environ.get(WAIT_POLICY_VARIABLE, DEFAULT_WAIT_POLICY)
