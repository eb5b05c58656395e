#!/usr/bin/env python3
"""Compile the numba kernels of the common fits once, before ``make test`` starts its workers.

On a machine whose numba cache is cold (a fresh clone: CI), every process that
fits first compiles the kernels it calls -- for the closed-loop method about a
minute of one core -- and with two pytest workers, their fit processes and Dask
workers starting at once, the same kernels compile several times side by side
and the first fits of tests time out.  One short fit of each kind here (the
closed-loop method with the car's sensors at a constant and at a changing
speed, the thesis method) writes the cache (``cache=True`` kernels, in
``__pycache__`` beside their modules) that every later process reads.  With a
warm cache this takes a few seconds.  A failure is reported and does not stop
the tests (they report what is wrong).
"""

import sys
import time


def main() -> int:
    """Run the warm-up fits; return 0 (1 after a failure, which is printed)."""
    started = time.perf_counter()
    try:
        from steer_estimator import FitSettings, fit
        from steer_model.datasets import closed_loop_run, remnant_drive
        small = dict(population=10, generations=2)
        table = closed_loop_run('smooth', 'mixed-road', 12.0, 0.01, 1, 0.2)
        fit(table, FitSettings(**small))
        fit(table, FitSettings(method='thesis', **small))
        for scenario in ('mixed-road', 'mixed-road-speed'):
            drive, _ = remnant_drive('smooth', 0.1, 1200.0, scenario, 12.0, seed=1,
                                     sensors=True)
            fit(drive, FitSettings(**small))
    except Exception as error:      # the tests will say what is wrong; do not stop them here
        print(f'warm_numba_cache: warning: {type(error).__name__}: {error}', file=sys.stderr)
        return 1
    print(f'warm_numba_cache: numba kernels compiled or loaded in '
          f'{time.perf_counter() - started:.0f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
