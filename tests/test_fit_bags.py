"""steer-fit on bags (issue 5): the shipped bags, batch mode, bad bags, and replay.

The replay test plays a shipped bag into the estimator node (both in this
process, connected only by topics) and checks that the published profile is
the one ``steer-fit`` computes offline from the same bag with the same
settings and seed.
"""

import json
import os
import pathlib
import shutil
import time

from steer_common import domains
import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from steer_estimator.cli import load_input, main as steer_fit
from steer_estimator.estimation import FitSettings, estimate
from steer_estimator.estimator_node import EstimatorNode
from steer_msgs.msg import DriverProfile
from steer_common.bags import BagRecorder, DEFAULT_START_TIME_NS, SIGNAL_NAMES, write_bag
from steer_common.qos import PROFILE_QOS
from steer_sim.replay_node import ReplayNode

BAGS = pathlib.Path(__file__).resolve().parents[1] / 'bags'
STEP1 = BAGS / 'thesis_step1_table-2-2'
SET1 = BAGS / 'thesis_simplified_set-1'
STEP2 = BAGS / 'thesis_step2_salvucci-gray'
# the thesis bags hold the identification structure's noise-free response: the thesis method
FAST = ['--method', 'thesis', '--repetitions', '1', '--population', '40', '--generations', '10',
        '--no-progress']


def test_step1_bag_reaches_torque_vaf_999(tmp_path, capsys):
    out = tmp_path / 'fit.json'
    assert steer_fit([str(STEP1), '--method', 'thesis', '--output', 'torque',
                      '--repetitions', '1', '--truth', 'table-2-2', '--no-progress', '--json',
                      str(out)]) == 0
    document = json.loads(out.read_text())
    assert document['vaf']['torque'] >= 99.9
    assert document['input'] == str(STEP1)
    # the identifiable combinations of Table 2-2 come back
    for combo in document['combinations']:
        assert abs(document['combination_relative_error'][combo['name']]) < 0.01
    assert 'K_r' in document['unidentifiable']


def test_mcap_file_and_directory_give_the_same_window():
    from_directory = load_input(STEP1)
    from_file = load_input(STEP1 / 'thesis_step1_table-2-2.mcap')
    np.testing.assert_array_equal(from_directory.torque, from_file.torque)
    np.testing.assert_array_equal(from_directory.t, from_file.t)
    assert len(from_directory) == 5000


def test_batch_mode_prints_one_json_line_per_input_in_order(tmp_path, capsys):
    bad = tmp_path / 'not_a_bag'
    bad.mkdir()
    code = steer_fit([str(SET1), str(bad), str(STEP1), '--model', 'simplified',
                      '--output', 'wheel_angle', '--jobs', '2', '--json',
                      str(tmp_path / 'all.jsonl')] + FAST)
    captured = capsys.readouterr()
    assert code == 2                                   # one input was bad
    lines = captured.out.strip().splitlines()
    assert len(lines) == 3
    documents = [json.loads(line) for line in lines]
    assert [d['input'] for d in documents] == [str(SET1), str(bad), str(STEP1)]
    assert 'error' in documents[1] and 'not_a_bag' in captured.err
    assert documents[0]['vaf']['wheel_angle'] > 99.0
    assert documents[0]['model'] == 'simplified'
    assert (tmp_path / 'all.jsonl').read_text().strip().splitlines() == lines


def _truncated_copy(tmp_path, fraction=0.1):
    copy = tmp_path / 'truncated'
    shutil.copytree(SET1, copy)
    mcap = copy / 'thesis_simplified_set-1.mcap'
    mcap.write_bytes(mcap.read_bytes()[: int(mcap.stat().st_size * fraction)])
    return copy


def test_a_bag_cut_after_some_chunks_is_fitted_with_a_note(tmp_path, capsys):
    # the shipped bag's first chunks are complete at half its size: a recording killed
    # there, whose samples up to the cut are fitted, and the note says so
    bag = _truncated_copy(tmp_path, 0.5)
    out = tmp_path / 'fit.json'
    assert steer_fit([str(bag), '--json', str(out)] + FAST) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f'steer-fit: {bag}: note: unfinished recording')
    document = json.loads(out.read_text())
    assert document['input_note'].startswith('unfinished recording')
    whole = load_input(SET1)
    assert 0 < document['n_samples'] < len(whole)


def test_a_recovered_bag_that_cannot_be_fitted_is_one_error_line_with_the_note(tmp_path,
                                                                                capsys):
    # found by bench/fuzz_inputs.py: a killed recording holding too little to fit printed
    # its note and then the error (two lines for a bad input)
    table = load_input(SET1)
    bag = tmp_path / 'killed'
    with BagRecorder(bag, chunk_s=0.5, ground_truth=False) as recorder:
        for k, t in enumerate(table.t[:300].tolist()):
            recorder.write_sample(DEFAULT_START_TIME_NS + int(np.rint(t * 1e9)),
                                  {n: getattr(table, n)[k] for n in SIGNAL_NAMES})
    mcap = bag / 'killed.mcap'
    data = mcap.read_bytes()
    first = 8 + 9 + int.from_bytes(data[9:17], 'little')        # the header, then a chunk
    end = first + 9 + int.from_bytes(data[first + 1:first + 9], 'little')
    mcap.write_bytes(data[:end + 100])                           # killed after 0.5 s
    assert steer_fit([str(bag)] + FAST) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('steer-fit: error: ')
    assert '(note: unfinished recording' in err[0] and 'read the 200 messages' in err[0]
    # steer-fleet's worker keeps the note on the error row (its input_note column)
    from steer_fleet import fleet
    row, = fleet.fit_input(fleet.FitTask(str(bag), 'bag', None, 'cfg', 'd', None, FitSettings()))
    assert row['error'] and row['input_note'].startswith('unfinished recording'), row


def _bag_without_metadata(tmp_path):
    empty = tmp_path / 'no_metadata'
    empty.mkdir()
    (empty / 'notes.txt').write_text('no bag here')
    return empty


def _corrupted_copy(tmp_path):
    copy = tmp_path / 'corrupted.mcap'
    data = bytearray((SET1 / 'thesis_simplified_set-1.mcap').read_bytes())
    middle = len(data) // 2
    data[middle:middle + 64] = bytes(64)
    copy.write_bytes(bytes(data))
    return copy


@pytest.mark.parametrize('make_input, extra, message', [
    (_truncated_copy, [], 'truncat'),
    (_bag_without_metadata, [], 'metadata'),
    (_corrupted_copy, [], ''),
    (lambda tmp: SET1, ['--topic', 'torque=/no/such/topic'], '/no/such/topic'),
    (lambda tmp: SET1, ['--topic', 'nonsense'], 'NAME=TOPIC'),
])
def test_bad_bags_exit_2_with_one_line(tmp_path, capsys, make_input, extra, message):
    path = make_input(tmp_path)
    out = tmp_path / 'never.json'
    assert steer_fit([str(path), '--json', str(out)] + extra + FAST) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith('steer-fit: error:') and len(err.splitlines()) == 1
    assert message.lower() in err.lower()
    assert 'Traceback' not in err
    assert not out.exists()


def test_topic_overrides_are_refused_for_csv(tmp_path, capsys):
    csv = tmp_path / 'x.csv'
    csv.write_text('t,curvature,lateral_error,torque,wheel_angle\n0,0,0,0,0\n0.01,0,0,0,0\n')
    assert steer_fit([str(csv), '--topic', 'torque=/x'] + FAST) == 2
    assert 'bag inputs' in capsys.readouterr().err


def test_renamed_topics_are_read_with_topic_overrides(tmp_path, capsys):
    table = load_input(SET1)
    renamed = tmp_path / 'renamed'
    write_bag(renamed, table, topics={'torque': '/driver/torque'})
    assert steer_fit([str(renamed), '--model', 'simplified', '--output', 'wheel_angle']
                     + FAST) == 2
    assert '/steering/torque' in capsys.readouterr().err
    assert steer_fit([str(renamed), '--model', 'simplified', '--output', 'wheel_angle',
                      '--topic', 'torque=/driver/torque'] + FAST) == 0


def _replay_into_estimator(bag, parameters):
    """Play ``bag`` into an estimator node; return its first profile and its counters."""
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    with domains.domain_id() as domain_id:
        ctx = Context()
        rclpy.init(context=ctx, domain_id=domain_id)
        try:
            estimator = EstimatorNode(context=ctx, parameter_overrides=[
                Parameter(k, value=v) for k, v in parameters.items()])
            replay = ReplayNode(context=ctx, parameter_overrides=[
                Parameter('bag', value=str(bag)), Parameter('rate', value=4.0),
                Parameter('wait_for_subscribers', value=1)])
            listener = rclpy.create_node('listener', context=ctx)
            profiles = []
            listener.create_subscription(DriverProfile, 'driver_profile', profiles.append,
                                         PROFILE_QOS)
            executor = SingleThreadedExecutor(context=ctx)
            for node in (estimator, replay, listener):
                executor.add_node(node)
            deadline = time.monotonic() + 120.0
            while not profiles and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.01)
            counters = estimator.counters()
            for node in (replay, estimator, listener):
                node.destroy_node()
        finally:
            ctx.try_shutdown()
    assert profiles, f'no profile published; estimator counters {counters}'
    return profiles[0], counters


@pytest.mark.serial        # replays in real time: a starved process loses best-effort samples
def test_replay_into_the_estimator_gives_the_steer_fit_estimate():
    settings = {'population': 40, 'generations': 10, 'seed': 4}
    # the window's own fit on driver_profile (accumulate, the default, would pool it)
    profile, counters = _replay_into_estimator(STEP1, dict(
        window_s=50.0, hop_s=50.0, method='thesis', model='full', output='both',
        min_vaf=50.0, accumulate=False, **settings))
    assert sum(counters['received'].values()) == 4 * 5000
    assert profile.sample_count == 5000 and profile.method == 'thesis'
    offline = estimate(load_input(STEP1), FitSettings(
        method='thesis', model='full', output='both', initial_state='estimate', dt=0.01,
        **settings), 1, progress=False).best
    # What the data determine agrees tightly; K_p, K_c, K_r lie on the
    # unidentifiable direction (see test_estimator_node).
    online = dict(zip(profile.combination_names, profile.combination_values))
    for combo in offline.combinations:
        assert online[combo['name']] == pytest.approx(combo['value'], rel=1e-6)
    values = dict(zip(profile.parameter_names, profile.values))
    for name in ('T_I', 'T_L'):
        assert values[name] == pytest.approx(offline.parameters[name], rel=1e-6)
    assert profile.vaf_torque == pytest.approx(offline.vaf['torque'], abs=1e-6)


@pytest.mark.serial        # replays in real time: a starved process loses best-effort samples
def test_replay_of_a_closed_loop_drive_gives_the_closed_loop_estimate():
    # the default method on the step-2 bag (a different driver model in closed loop,
    # with remnant): the node publishes what steer-fit computes from the same bag.  The
    # cybernetic model does not explain that driver (coloured innovations: the node
    # refuses such a window by default), so the refusal thresholds are lifted here.
    profile, counters = _replay_into_estimator(STEP2, dict(
        window_s=60.0, hop_s=60.0, seed=2, accumulate=False,
        engine_options='max_relative_std=1e9,max_std_inflation=100'))
    assert sum(counters['received'].values()) == 4 * 6000
    assert profile.method == 'closed-loop' and profile.identified_output == 'torque'
    assert np.isnan(profile.vaf_wheel_angle) and profile.vaf_closed_loop_wheel_angle > 50
    offline = estimate(load_input(STEP2), FitSettings(seed=2, dt=0.01), 1,
                       progress=False).best
    assert offline.refusal is not None      # the node would not publish it
    online = dict(zip(profile.combination_names, profile.combination_values))
    for combo in offline.combinations:
        assert online[combo['name']] == pytest.approx(combo['value'], rel=1e-6)
    assert profile.vaf_torque == pytest.approx(offline.vaf['torque'], abs=1e-6)
    assert profile.std_inflation == pytest.approx(offline.std_inflation, rel=1e-9)
