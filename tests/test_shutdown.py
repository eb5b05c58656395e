"""SIGINT and SIGTERM to the process group end every node and steer-demo cleanly.

Each program runs as a real process in a process group of its own, as a
terminal or ``ros2 launch`` runs it; once it is up, SIGINT or SIGTERM is sent
to the group (``os.killpg``), once or three times in a row (Ctrl-C reaches
every process of the group, and ``ros2 launch`` forwards it as well, so a
node gets it more than once).  Each must exit with code 0, print no
traceback, and -- the estimator, also inside ``steer-demo`` -- leave no fit
process behind (it runs in a session of its own, so the group's signal does
not reach it: the node must stop it).

All cases run at the same time (a module fixture) to keep the wall time to
seconds; each case is then its own test.
"""

import os
import pathlib
import signal
import subprocess
import sys
import time

from steer_common import domains
import pytest

#: Timing-sensitive (stop signals at wall-time moments): ``make test`` runs the tests marked
#: ``serial`` alone, after the others (pytest.ini).
pytestmark = pytest.mark.serial

ROOT = pathlib.Path(__file__).resolve().parents[1]
BIN = pathlib.Path(sys.executable).parent

#: program, arguments, what it logs once it is up (stderr), whether it has a fit process
PROGRAMS = {
    'estimator': ([], 'fits in a process', True),
    'controller': ([], 'mode shared', False),
    'simulator': ([], "[simulator]: driver 'smooth' on", False),
    'replay': ([str(ROOT / 'bags' / 'demo_drive_switch')], '[replay]: playing', False),
    'steer-demo': (['--plot', ''], "[simulator]: driver 'smooth' on", True),
}
#: (program, signal, how many times)
CASES = [(program, sig, times) for program in PROGRAMS
         for sig, times in (('SIGINT', 3), ('SIGTERM', 1))]
CASES += [('estimator', 'SIGINT', 1), ('estimator', 'SIGTERM', 3)]
START_TIMEOUT = 60.0
EXIT_TIMEOUT = 30.0


def _children(pid):
    """Return the pids of the direct children of ``pid`` (all its threads')."""
    found = set()
    for task in pathlib.Path(f'/proc/{pid}/task').glob('*'):
        try:
            found.update(int(c) for c in (task / 'children').read_text().split())
        except OSError:
            pass
    return found


def _alive(pid):
    """Whether ``pid`` is a process that has not exited (a zombie has)."""
    try:
        stat = pathlib.Path(f'/proc/{pid}/stat').read_text()
    except OSError:
        return False
    return stat.rsplit(')', 1)[1].split()[0] not in ('Z', 'X')


class _Run:
    def __init__(self, program, sig, times, env, log_dir):
        self.program, self.sig, self.times = program, sig, times
        args, self.ready_marker, self.has_fit_process = PROGRAMS[program]
        self.stderr_path = log_dir / f'{program}-{sig}-{times}.err'
        self.stderr = open(self.stderr_path, 'w+')
        self.process = subprocess.Popen(
            [str(BIN / program)] + args, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
            stderr=self.stderr, env=env, start_new_session=True)
        self.ready_at = None
        self.fit_children = set()
        self.returncode = None
        self.stop_wall = None

    def text(self):
        self.stderr.flush()
        return self.stderr_path.read_text()

    def poll_ready(self):
        if self.ready_at is None and self.ready_marker in self.text():
            self.ready_at = time.monotonic()
        return self.ready_at is not None


@pytest.fixture(scope='module')
def runs(tmp_path_factory):
    log_dir = tmp_path_factory.mktemp('shutdown')
    with domains.domain_id() as domain:
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_LOG_DIR=str(log_dir / 'ros'),
                   ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', MPLBACKEND='Agg')
        env.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None)
        started = {case: _Run(*case, env, log_dir) for case in CASES}
        try:
            deadline = time.monotonic() + START_TIMEOUT
            pending = dict(started)
            while pending and time.monotonic() < deadline:
                for case, run in list(pending.items()):
                    if run.process.poll() is not None:
                        del pending[case]        # died before it was up: reported below
                    elif run.poll_ready() and time.monotonic() > run.ready_at + 0.5:
                        # up and spinning for half a second: the fit process started with it
                        run.fit_children = _children(run.process.pid)
                        run.stop_wall = time.monotonic()
                        for i in range(run.times):
                            if i:
                                time.sleep(0.1)
                            os.killpg(run.process.pid, getattr(signal, run.sig))
                        del pending[case]
                time.sleep(0.05)
            for run in started.values():
                try:
                    run.returncode = run.process.wait(EXIT_TIMEOUT)
                except subprocess.TimeoutExpired:
                    pass
                if run.stop_wall is not None:
                    run.stop_wall = time.monotonic() - run.stop_wall
            yield started
        finally:
            for run in started.values():
                if run.process.poll() is None:
                    os.killpg(run.process.pid, signal.SIGKILL)
                    run.process.wait()
                for child in run.fit_children:
                    if _alive(child):
                        os.kill(child, signal.SIGKILL)
                run.stderr.close()


@pytest.mark.parametrize('case', CASES, ids=lambda c: f'{c[0]}-{c[1]}x{c[2]}')
def test_a_stop_signal_to_the_group_ends_it_with_exit_code_0_and_no_traceback(runs, case):
    run = runs[case]
    text = run.text()
    assert run.ready_at is not None, f'{run.program} did not come up:\n{text[-3000:]}'
    assert run.returncode is not None, \
        f'{run.program} runs on {EXIT_TIMEOUT:g} s after {run.sig} x{run.times}:\n{text[-3000:]}'
    assert run.returncode == 0, (run.returncode, text[-3000:])
    assert 'Traceback' not in text and 'Exception ignored' not in text, text[-3000:]
    if run.has_fit_process:
        assert run.fit_children, f'{run.program}: no fit process was found to check'
        left = [pid for pid in run.fit_children if _alive(pid)]
        assert not left, f'{run.program}: fit process(es) {left} still running after its exit'
