"""Fixtures shared by the estimator's tests."""

import subprocess
import sys

import pytest


def _outputs_side_by_side(script, count, timeout=300.0):
    """Run ``python -c script`` in ``count`` processes at once; return their stdouts.

    Side by side, not one after another: each process has its own memory
    layout, which is what a reproducibility test must vary.  A process that
    fails fails the test with its stderr.
    """
    children = [subprocess.Popen([sys.executable, '-c', script], stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True) for _ in range(count)]
    try:
        runs = [(child.communicate(timeout=timeout), child.returncode) for child in children]
    finally:
        for child in children:
            child.kill()
            child.wait()
    for (_, stderr), returncode in runs:
        assert returncode == 0, stderr
    return [stdout for (stdout, _), _ in runs]


@pytest.fixture
def outputs_side_by_side():
    """:func:`_outputs_side_by_side`: ``(script, count) -> [stdout, ...]``."""
    return _outputs_side_by_side
