"""steer-record's bags stay readable after a kill at any moment (issue 11, item 4).

``steer-record`` runs in a subprocess: rows are fed to ``--csv -`` through a
pipe (or it simulates a long drive), it is SIGKILLed at several moments, and
the bag it leaves is read with :func:`steer_common.bags.read_bag`: no error,
exactly the first samples fed (bit for bit), nothing fed well before the
kill missing, and the note of a recovered recording.  SIGTERM and a bad row
finish the bag instead.
"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from steer_common import bags
from steer_common.bags import read_bag

#: Timing-sensitive (kills at wall-time moments; rows fed SETTLED_S before a kill must be in the
#: bag): ``make test`` runs the tests marked ``serial`` alone, after the others (pytest.ini).
pytestmark = pytest.mark.serial

HEADER = 't,curvature,lateral_error,torque,wheel_angle\n'
#: Rows fed this long before a kill must be in the bag: the recorder writes a chunk at least
#: once a second of wall time (IDLE_FLUSH_S and BagRecorder's sync_s), plus slack for a
#: loaded machine.
SETTLED_S = 3.0


def _env():
    import steer_model
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(
        [str(Path(bags.__file__).parents[1]), str(Path(steer_model.__file__).parents[1]),
         str(Path(__file__).resolve().parents[1])]
        + [p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p])
    return env


def _recorder(bag, *args, stdin=None):
    return subprocess.Popen([sys.executable, '-m', 'steer_sim.record', str(bag), *args],
                            stdin=stdin, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=_env())


def _rows(n, seed=0):
    """Rows of a drive at 100 Hz with random values (every bit matters)."""
    rng = np.random.default_rng(seed)
    values = rng.standard_normal((n, 4)) * np.array([1e-3, 0.5, 2.0, 0.05])
    return [f'{k / 100:.2f},' + ','.join(repr(float(v)) for v in values[k]) + '\n'
            for k in range(n)]


def _feed(process, rows, pace, pause_at=None, pause_s=0.0):
    """Write ``rows`` to stdin in blocks of 20 every ``pace`` s; return (row, wall time) fed."""
    fed = []
    process.stdin.write(HEADER.encode())
    process.stdin.flush()
    for start in range(0, len(rows), 20):
        if pause_at is not None and start == pause_at:
            time.sleep(pause_s)
        process.stdin.write(''.join(rows[start:start + 20]).encode())
        process.stdin.flush()
        fed.append((start + len(rows[start:start + 20]), time.monotonic()))
        time.sleep(pace)
    return fed


def _check_prefix(table, rows):
    expected = np.array([[float(c) for c in r.split(',')] for r in rows[:len(table)]])
    np.testing.assert_array_equal(table.curvature, expected[:, 1])
    np.testing.assert_array_equal(table.torque, expected[:, 3])
    np.testing.assert_allclose(table.t, expected[:, 0] - expected[0, 0], rtol=0, atol=1e-9)


@pytest.mark.parametrize('kill_after, pause', [(2.2, False), (4.7, False), (6.0, True)])
def test_sigkill_while_rows_stream_in_leaves_the_rows_up_to_near_the_kill(
        tmp_path, kill_after, pause):
    bag = tmp_path / 'live'
    rows = _rows(4000)
    process = _recorder(bag, '--csv', '-', stdin=subprocess.PIPE)
    try:
        # 20 rows (0.2 s of data) every 0.05 s: four times real time; with a pause, the
        # feeder stops for 3.5 s before the kill (the recorder flushes when idle)
        per_block = 0.05
        blocks = int(kill_after / per_block)
        if pause:
            blocks -= int(3.5 / per_block)
        fed = _feed(process, rows[:blocks * 20], per_block)
        if pause:
            time.sleep(3.5)
        killed_at = time.monotonic()
        process.send_signal(signal.SIGKILL)
        process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(timeout=30)
    assert process.returncode == -signal.SIGKILL
    table, meta = read_bag(bag)               # readable: no error, no traceback
    total = fed[-1][0]
    settled = max([n for n, at in fed if at <= killed_at - SETTLED_S], default=0)
    assert settled <= len(table) <= total
    if pause:
        assert len(table) == total            # everything fed before the pause was written
    _check_prefix(table, rows)
    assert meta.info.recovered and 'unfinished recording' in meta.info.recovered
    assert meta.info.custom_data['steer.source'] == 'csv (stdin)'
    # metadata.yaml existed from the start (its counts lag the data)
    assert (bag / 'metadata.yaml').is_file()


def test_sigkill_during_a_long_simulation(tmp_path):
    from steer_sim.record import closed_loop_simulation, closed_loop_steps
    lengths = []
    for kill_after in (2.0, 4.5):
        bag = tmp_path / f'sim_{kill_after}'
        process = _recorder(bag, '--driver', 'smooth', '--scenario', 'mixed-road',
                            '--duration', '3000', '--remnant', '0.2', '--seed', '4')
        try:
            deadline = time.monotonic() + 120
            while not (bag / 'metadata.yaml').exists() and time.monotonic() < deadline:
                time.sleep(0.02)
            time.sleep(kill_after)
            process.send_signal(signal.SIGKILL)
            process.communicate(timeout=30)
        finally:
            if process.poll() is None:
                process.kill()
                process.wait(timeout=30)
        table, meta = read_bag(bag)
        assert 0 < len(table) < 300_000 and meta.info.recovered
        assert meta.ground_truth and meta.ground_truth[0].time == 0.0
        lengths.append(len(table))
    # the samples are the simulation's own, bit for bit, up to the kill
    sim = closed_loop_simulation('smooth', 'mixed-road', 3000.0, 0.01, 4, 0.2)
    reference = []
    for row, _ in closed_loop_steps(sim):
        reference.append(row)
        if len(reference) == max(lengths):
            break
    reference = np.array(reference)
    for bag, n in zip(sorted(tmp_path.iterdir()), lengths):
        table, _ = read_bag(bag)
        np.testing.assert_array_equal(table.torque, reference[:n, 3])
        np.testing.assert_array_equal(table.lateral_error, reference[:n, 2])
    assert lengths[1] > lengths[0]


def test_sigterm_finishes_the_bag(tmp_path):
    bag = tmp_path / 'stopped'
    rows = _rows(600, seed=1)
    process = _recorder(bag, '--csv', '-', stdin=subprocess.PIPE)
    try:
        fed = _feed(process, rows, 0.01)
        deadline = time.monotonic() + 120       # the recorder has started (and installed its
        while not (bag / 'metadata.yaml').exists() and time.monotonic() < deadline:
            time.sleep(0.02)                    # signal handlers) when the bag exists
        time.sleep(2.0)
        process.send_signal(signal.SIGTERM)
        _, err = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(timeout=30)
    assert process.returncode == 130, err
    err = err.decode()
    assert err.count('\n') == 1 and 'interrupted;' in err and 'holds the first 600' in err
    table, meta = read_bag(bag)
    assert len(table) == fed[-1][0] == 600 and meta.info.recovered is None
    _check_prefix(table, rows)


def test_a_bad_row_on_stdin_ends_the_recording_with_one_line(tmp_path):
    bag = tmp_path / 'bad'
    rows = _rows(300, seed=2)
    rows[250] = '2.50,0.001,nan,0.1,0.01\n'
    process = subprocess.run([sys.executable, '-m', 'steer_sim.record', str(bag), '--csv', '-'],
                             input=(HEADER + ''.join(rows)).encode(), capture_output=True,
                             env=_env(), timeout=120)
    err = process.stderr.decode()
    assert process.returncode == 2 and err.count('\n') == 1, err
    assert err.startswith('steer-record: error: <stdin>: line 252: column lateral_error is nan')
    assert 'holds the 250 samples before it' in err and 'Traceback' not in err
    table, meta = read_bag(bag)
    assert len(table) == 250 and meta.info.recovered is None
    _check_prefix(table, rows)
    # a bad header: nothing is written
    bad = subprocess.run([sys.executable, '-m', 'steer_sim.record', str(tmp_path / 'none'),
                          '--csv', '-'], input=b'time,x\n0,1\n', capture_output=True,
                         env=_env(), timeout=120)
    assert bad.returncode == 2 and b'missing column(s)' in bad.stderr
    assert not (tmp_path / 'none').exists()
