"""steer-fleet's output table is never overwritten non-atomically (issue 11, item 4).

``fleet.write_table`` writes a temporary file in the same directory, fsyncs it
and renames it over the table.  An exception in the middle of the write, a
SIGKILL of a process in the middle of writes, and a ``steer-fleet`` run killed
while writing its table each leave the previous table whole and readable by
pyarrow, and a new run resumes from it.
"""

import os
import signal
import subprocess
import sys
import textwrap
import time

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from steer_fleet import fleet
from steer_fleet.fleet_cli import main
from steer_model.datasets import closed_loop_run
from steer_model.io import write_signal_csv

FAST = ['--population', '40', '--generations', '8', '--no-progress', '--dashboard-address',
        'none', '--workers', '1']


def _table(generation, rows):
    """Make a fleet table whose rows all carry ``generation`` (seed), one per input."""
    return fleet.rows_to_table([{'input': f'/drive_{k:06d}.csv', 'seed': generation,
                                 'error': f'row {k} of generation {generation}'}
                                for k in range(rows)])


def _temporaries(directory, base='profiles.parquet'):
    return sorted(n for n in os.listdir(directory) if n.startswith(f'.{base}.tmp'))


def test_an_exception_during_the_write_leaves_the_previous_table(tmp_path, monkeypatch):
    out = tmp_path / 'profiles.parquet'
    fleet.write_table(_table(1, 50), out)
    before = out.read_bytes()
    original = pq.write_table

    def failing(table, where, **kwargs):
        where.write(b'PAR1 half a table')      # some bytes reach the temporary file ...
        raise OSError(28, 'No space left on device')    # ... then the disk is full

    monkeypatch.setattr(pq, 'write_table', failing)
    with pytest.raises(OSError, match='No space left'):
        fleet.write_table(_table(2, 80), out)
    monkeypatch.setattr(pq, 'write_table', original)
    assert out.read_bytes() == before
    table = fleet.read_table(out)
    assert table.num_rows == 50 and set(table.column('seed').to_pylist()) == {1}
    assert _temporaries(tmp_path) == []
    # a write that fails before any byte (pyarrow cannot convert) changes nothing either
    with pytest.raises(ValueError, match='cannot be read as int64'):
        fleet.write_table(pa.table({'input': ['/x.csv'], 'seed': ['not an integer']}), out)
    assert out.read_bytes() == before and _temporaries(tmp_path) == []
    # nor one pyarrow has no cast for at all (a list where a string belongs)
    with pytest.raises(ValueError, match='list<item: int64> cannot be read as string'):
        fleet.write_table(pa.table({'input': [[1, 2]]}), out)
    assert out.read_bytes() == before and _temporaries(tmp_path) == []


WRITER = textwrap.dedent('''
    import sys
    from steer_fleet import fleet
    out, rows = sys.argv[1], int(sys.argv[2])
    tables = [fleet.rows_to_table([{'input': f'/drive_{k:06d}.csv', 'seed': g,
                                    'error': 'x' * 200 + str(k)} for k in range(rows)])
              for g in range(2)]
    print('ready', flush=True)
    generation = 0
    while True:
        fleet.write_table(tables[generation % 2], out)
        generation += 1
''')


def test_sigkill_at_any_moment_leaves_a_whole_table(tmp_path):
    out = tmp_path / 'profiles.parquet'
    rows = 40_000
    writer = subprocess.Popen([sys.executable, '-c', WRITER, str(out), str(rows)],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert writer.stdout.readline().strip() == 'ready'
        deadline = time.monotonic() + 60
        while not out.exists() and time.monotonic() < deadline:
            time.sleep(0.01)
        kills_mid_write = 0
        for delay in (0.0, 0.017, 0.039, 0.063, 0.1):
            # wait until a write is under way (its temporary file exists), then kill
            while not _temporaries(tmp_path) and time.monotonic() < deadline:
                time.sleep(0.001)
            time.sleep(delay)
            kills_mid_write += bool(_temporaries(tmp_path))
            writer.send_signal(signal.SIGKILL)
            writer.wait(timeout=30)
            table = pq.read_table(out)          # pyarrow reads it: the previous table, whole
            assert table.num_rows == rows
            assert len(set(table.column('seed').to_pylist())) == 1
            writer = subprocess.Popen([sys.executable, '-c', WRITER, str(out), str(rows)],
                                      stdout=subprocess.PIPE, text=True)
            assert writer.stdout.readline().strip() == 'ready'
        assert kills_mid_write >= 3, 'the kills did not land in the middle of writes'
        # the last writer too is killed in the middle of a write, so that a dead writer's
        # temporary file is there for the next write to remove
        while not _temporaries(tmp_path) and time.monotonic() < deadline:
            time.sleep(0.001)
    finally:
        writer.kill()
        writer.wait(timeout=30)
    # the dead writers' temporary files are removed by the next write
    assert _temporaries(tmp_path)
    fleet.write_table(_table(3, 10), out)
    assert _temporaries(tmp_path) == []
    assert fleet.read_table(out).num_rows == 10


def _drive(path, driver='smooth', seed=0):
    path.parent.mkdir(parents=True, exist_ok=True)
    write_signal_csv(path, closed_loop_run(driver, 'curvy-road', 12.0, 0.01, seed, 0.01))
    return str(path)


HELD_WRITE = textwrap.dedent('''
    import os, sys, time
    import pyarrow.parquet as pq
    written = pq.write_table

    def held(table, where, **kwargs):
        # write the new table into the temporary file, then stop before it is renamed
        written(table, where, **kwargs)
        where.flush()
        open(sys.argv[1], 'w').close()
        time.sleep(600)

    pq.write_table = held
    from steer_fleet.fleet_cli import main
    sys.exit(main(sys.argv[2:]))
''')


def test_a_fleet_run_killed_while_writing_keeps_its_table_and_the_next_resumes(
        tmp_path, capsys):
    data = tmp_path / 'fleet'
    first = [_drive(data / 'smooth' / 'drive_0.csv', 'smooth', 0),
             _drive(data / 'tight' / 'drive_0.csv', 'tight', 1)]
    out = tmp_path / 'profiles.parquet'
    argv = [str(data), '--out', str(out)] + FAST
    assert main(argv) == 0
    before = out.read_bytes()
    assert {r['input'] for r in pq.read_table(out).to_pylist()} == set(first)
    new = _drive(data / 'smooth' / 'drive_1.csv', 'smooth', 2)
    capsys.readouterr()

    # the second run fits the new drive and is killed (with its workers) in its write
    marker = tmp_path / 'writing'
    run = subprocess.Popen([sys.executable, '-c', HELD_WRITE, str(marker)] + argv,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           start_new_session=True)
    try:
        deadline = time.monotonic() + 240
        while not marker.exists() and run.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert marker.exists(), run.communicate(timeout=30)[1].decode()[-2000:]
        assert _temporaries(tmp_path)              # the new table is in its temporary file
    finally:
        os.killpg(run.pid, signal.SIGKILL)
        run.communicate(timeout=60)
    assert out.read_bytes() == before               # the previous table, untouched
    assert fleet.read_table(out).num_rows == 2

    # the next run keeps the two rows, fits the new drive only, and cleans up
    assert main(argv) == 0
    assert '1 to fit, 2 up to date' in capsys.readouterr().err
    rows = {r['input']: r for r in pq.read_table(out).to_pylist()}
    assert set(rows) == set(first) | {new}
    assert all(rows[path]['error'] is None for path in rows)
    old = {r['input']: r for r in pq.read_table(pa.BufferReader(before)).to_pylist()}
    assert all(rows[path]['fitted_at'] == old[path]['fitted_at'] for path in first)
    assert _temporaries(tmp_path) == []
