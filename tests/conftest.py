"""Session set-up of the cross-package tests: the colcon build of test_colcon_subset.py.

``tests/test_colcon_subset.py`` needs ``colcon build --packages-up-to
steer_estimator`` into a fresh prefix: about 20 s, mostly one core compiling
steer_msgs.  When that test is collected, the build starts in the background
as soon as collection ends, at a lower priority (``nice`` 10: the tests that
run meanwhile keep the cores they ask for), and the ``colcon_subset``
fixture waits for it.  It is the same build at another time; its own wall
time is reported with the test.
"""

import os
import pathlib
import re
import shutil
import subprocess
import sys
import tempfile
import time

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
VENV = pathlib.Path(sys.prefix)
_BUILD = {}


def colcon_command(base):
    """The colcon build of the estimator's packages into ``base``, as the Makefile builds."""
    return [str(VENV / 'bin' / 'colcon'), '--log-base', str(base / 'log'), 'build',
            '--base-paths', str(ROOT / 'src'), '--build-base', str(base / 'build'),
            '--install-base', str(base / 'install'), '--metas', str(ROOT / 'colcon.meta'),
            '--packages-up-to', 'steer_estimator',
            '--event-handlers', 'desktop_notification-', 'console_stderr-',
            '--cmake-args', f'-DPython3_EXECUTABLE={VENV / "bin" / "python3"}']


def colcon_environment():
    """The Makefile's environment for colcon: the venv is the underlay, nothing else."""
    env = {key: value for key, value in os.environ.items()
           if not key.startswith(('AMENT_', 'COLCON_', 'CMAKE_', 'PYTHONPATH', '_ROS_WHEELS'))}
    env.update(AMENT_PREFIX_PATH=str(VENV), CMAKE_PREFIX_PATH=str(VENV), VIRTUAL_ENV=str(VENV),
               PATH=f'{VENV / "bin"}:{env.get("PATH", "/usr/bin:/bin")}')
    return env


def _start_build():
    base = pathlib.Path(tempfile.mkdtemp(prefix='steer_colcon_subset_'))
    log = open(base / 'colcon.out', 'w')
    process = subprocess.Popen(colcon_command(base), cwd=base, env=colcon_environment(),
                               stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                               preexec_fn=lambda: os.nice(10))
    _BUILD.update(base=base, process=process, log=log, started=time.monotonic())


def pytest_collection_finish(session):
    """Start the build if test_colcon_subset.py is among the collected tests."""
    if any(pathlib.Path(str(item.fspath)).name == 'test_colcon_subset.py'
           for item in session.items):
        _start_build()


def pytest_sessionfinish(session, exitstatus):
    """Stop a build still running and remove its prefix."""
    process = _BUILD.get('process')
    if process is not None:
        if process.poll() is None:
            process.kill()
            process.wait()
        _BUILD['log'].close()
        shutil.rmtree(_BUILD['base'], ignore_errors=True)


@pytest.fixture(scope='session')
def colcon_subset():
    """Wait for the build; return (base, packages installed, colcon's seconds)."""
    if 'process' not in _BUILD:
        _start_build()
    process, base = _BUILD['process'], _BUILD['base']
    returncode = process.wait(timeout=600)
    _BUILD['log'].flush()
    output = (base / 'colcon.out').read_text()
    assert returncode == 0, output[-6000:]
    built = {p.name for p in (base / 'install').iterdir() if p.is_dir()}
    # colcon's own figure (the fixture may have been asked long after the build ended)
    match = re.search(r'Summary: .* finished \[([0-9.]+)s\]', output)
    seconds = float(match.group(1)) if match else time.monotonic() - _BUILD['started']
    return base, built, seconds
