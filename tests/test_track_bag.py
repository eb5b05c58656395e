"""steer-track on the shipped demo bag (issue 19): one row per hop and kind, the switch found."""

import pathlib

import pyarrow.parquet as pq
from steer_estimator.track import COLUMNS, main as steer_track

DEMO = pathlib.Path(__file__).resolve().parents[1] / 'bags' / 'demo_drive_switch'


def test_demo_bag_track_finds_the_switch(tmp_path, capsys):
    """Drive smooth, then tight from 60 s (bags/README.md): one change within 20 s."""
    out = tmp_path / 'track.parquet'
    rc = steer_track([str(DEMO), '--out', str(out), '--yaw-moment-std', '0', '--population',
                      '30', '--generations', '4', '--no-progress'])
    assert rc == 0, capsys.readouterr().err
    rows = pq.read_table(out).to_pylist()
    assert tuple(rows[0]) == COLUMNS
    windows = [r for r in rows if r['kind'] == 'window']
    pooled = [r for r in rows if r['kind'] == 'accumulated']
    assert len(windows) == len(pooled) >= 15
    assert [r['t_end'] for r in windows] == [r['t_end'] for r in pooled]
    steps = [b['t_end'] - a['t_end'] for a, b in zip(windows, windows[1:])]
    assert all(abs(s - 5.0) < 1e-6 for s in steps)              # every 5 s hop fitted
    changes = [r['t_end'] for r in pooled if r['change']]
    assert len(changes) == 1 and 60.0 < changes[0] <= 80.0, changes
    # before the switch the pool is smooth's (G*K_p 56.9), at the end tight's (30.7)
    before = [r for r in pooled if r['published'] and r['t_end'] <= 60.0]
    after = [r for r in pooled if r['published'] and r['t_end'] > changes[0]]
    assert before and after
    assert abs(before[-1]['G*K_p'] - 56.91) < 3 * before[-1]['G*K_p_std']
    assert abs(after[-1]['G*K_p'] - 30.66) < 3 * after[-1]['G*K_p_std']
    assert after[-1]['G*K_p'] < before[-1]['G*K_p']
