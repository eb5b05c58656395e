"""FitProcess: the engine in a child process gives what it gives in this one."""

import os
import signal
import subprocess
import sys

import numpy as np
import pytest
from steer_estimator.estimation import FitSettings, fit
from steer_estimator.excitation import ExcitationError
from steer_estimator.fit_process import FitProcess, FitProcessError
from steer_model.datasets import remnant_drive
from steer_model.io import InputDataError

FAST = dict(population=16, generations=3, seed=2)


@pytest.fixture(scope='module')
def window():
    table, _ = remnant_drive('smooth', 0.15, 0.0, 'mixed-road', duration=12.0, seed=4)
    return table


@pytest.fixture
def fit_process():
    with FitProcess() as process:
        yield process


def test_the_child_fits_exactly_as_this_process_does(window, fit_process):
    settings = FitSettings(**FAST)
    generations = []
    child = fit_process(window, settings, progress=lambda *a: generations.append(a))
    here = fit(window, settings)
    assert fit_process.pid not in (None, os.getpid())
    # the same function and seed: the same GA, the same refinement (up to MINPACK's rounding)
    for name in ('T_I', 'T_L', 'tau_p'):
        assert child.parameters[name] == pytest.approx(here.parameters[name], rel=1e-6)
    assert child.vaf['torque'] == pytest.approx(here.vaf['torque'], abs=1e-6)
    assert child.kind == here.kind == 'global'
    # progress is relayed: one call per GA generation, in order
    assert [g[0] for g in generations] == sorted(g[0] for g in generations)
    assert len(generations) >= FAST['generations']
    # a warm start from the child's own result, in the same child
    warm = fit_process(window, settings, initial=child)
    assert warm.kind == 'warm_start' and fit_process.starts == 1


def test_the_engines_exceptions_arrive_with_their_type(window, fit_process):
    flat = type(window)(t=window.t, curvature=np.zeros_like(window.curvature),
                        lateral_error=np.full_like(window.lateral_error, 0.1),
                        torque=window.torque, wheel_angle=window.wheel_angle)
    with pytest.raises(ExcitationError, match='persistently exciting'):
        fit_process(flat, FitSettings(**FAST))
    short = type(window)(t=window.t[:50], curvature=window.curvature[:50],
                         lateral_error=window.lateral_error[:50],
                         torque=window.torque[:50], wheel_angle=window.wheel_angle[:50])
    with pytest.raises(InputDataError):
        fit_process(short, FitSettings(**FAST))
    # the same child goes on
    assert fit_process.starts == 1
    assert fit_process(window, FitSettings(**FAST)).kind == 'global'


def test_a_progress_callback_that_raises_cancels_the_fit(window, fit_process):
    class Stop(Exception):
        pass

    def stop(generation, generations, best_cost):
        raise Stop()

    fit_process.start()
    first = fit_process.pid
    with pytest.raises(Stop):
        fit_process(window, FitSettings(**FAST), progress=stop)
    assert fit_process.pid is None                 # stopped at once, not left computing
    assert fit_process(window, FitSettings(**FAST)).kind == 'global'
    assert fit_process.starts == 2 and fit_process.pid != first


def test_a_child_that_dies_during_a_fit_is_an_error_then_replaced(window, fit_process):
    fit_process.start()
    pid = fit_process.pid
    killed = []

    def kill_it(generation, generations, best_cost):
        if not killed:
            killed.append(generation)
            os.kill(pid, signal.SIGKILL)

    with pytest.raises(FitProcessError, match=r'died during the fit \(exit code -9\)'):
        fit_process(window, FitSettings(**FAST), progress=kill_it)
    assert fit_process(window, FitSettings(**FAST)).kind == 'global'
    assert fit_process.starts == 2


def test_close_stops_the_child_and_a_later_call_starts_another(window):
    process = FitProcess()
    process.start()
    pid = process.pid
    process.close()
    assert process.pid is None
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)
    try:
        assert process(window, FitSettings(**FAST)).kind == 'global'
        assert process.starts == 2
    finally:
        process.close()


def test_a_child_that_cannot_start_is_a_clear_error(window, monkeypatch):
    monkeypatch.setattr(sys, 'executable', '/nonexistent/python')
    process = FitProcess()
    with pytest.raises(FitProcessError, match='could not be started'):
        process(window, FitSettings(**FAST))
    assert process.pid is None


def test_the_child_entry_point_refuses_bad_usage():
    done = subprocess.run([sys.executable, '-m', 'steer_estimator.fit_process'],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and 'usage' in done.stderr
