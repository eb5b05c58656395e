# In-process tests of the estimator node: private rclpy Context, free domain id,
# crafted ScalarStamped messages.
import math
import os
import threading
import time
from types import SimpleNamespace

from steer_common import domains
import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from steer_estimator import estimator_node
from steer_estimator.estimation import FitSettings, fit
from steer_estimator.estimator_node import (EstimatorConfigError, EstimatorNode, FitPolicy,
                                            main, SIGNAL_TOPICS)
from steer_model.datasets import closed_loop_run
from steer_model.observer import DisturbancePrior
from steer_model.io import SignalTable
from steer_msgs.msg import DriverProfile, EstimatorStatus, ScalarStamped
from steer_common.qos import DIAGNOSTICS_QOS, PROFILE_QOS, SIGNAL_QOS

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: I100

DT_NS = 10_000_000
FAST_GA = {'population': 30, 'generations': 5}
NEARLY_NOISE_FREE = 'observer_draws=0'


@pytest.fixture
def context():
    """Yield a private, initialised rclpy context on a free domain id."""
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    with domains.domain_id() as domain_id:
        ctx = Context()
        rclpy.init(context=ctx, domain_id=domain_id)
        try:
            yield ctx
        finally:
            ctx.try_shutdown()


def simulated_rows(duration, driver='tight', seed=4, remnant=0.002, scenario='mixed-road'):
    # the simulator's samples without depending on it: steer_sim's ClosedLoopSimulation
    # reproduces closed_loop_run sample for sample (steer_sim/test/test_simulation.py)
    table = closed_loop_run(driver, scenario, duration, 0.01, seed, remnant)
    columns = zip(table.t, table.curvature, table.lateral_error, table.torque, table.wheel_angle)
    return [SimpleNamespace(index=n, t=float(t), curvature=float(c), lateral_error=float(e),
                            torque=float(torque), wheel_angle=float(w))
            for n, (t, c, e, torque, w) in enumerate(columns)]


def table_of(rows):
    return SignalTable(np.array([r.t for r in rows]), np.array([r.curvature for r in rows]),
                       np.array([r.lateral_error for r in rows]),
                       np.array([r.torque for r in rows]), np.array([r.wheel_angle for r in rows]))


class Harness:
    """An estimator, a feeder publishing the four signals, and a listener."""

    def __init__(self, ctx, **parameters):
        # The simulated drives are all but noise-free, their wind at the centre of
        # gravity: the observer's error draws (a real car's sensor noise, a yaw moment)
        # would state an error these drives do not have, so the fits leave them out.
        options = ','.join(o for o in (NEARLY_NOISE_FREE, parameters.pop('engine_options', ''))
                           if o)
        parameters = dict({'yaw_moment_std': 0.0, 'engine_options': options}, **parameters)
        self.node = EstimatorNode(context=ctx, parameter_overrides=[
            Parameter(k, value=v) for k, v in parameters.items()])
        self.feeder = Node('feeder', context=ctx)
        self.pubs = {signal: self.feeder.create_publisher(ScalarStamped, topic, SIGNAL_QOS)
                     for signal, topic in SIGNAL_TOPICS.items()}
        self.diagnostics = []
        self.profiles = []
        self.window_profiles = []
        self.status = []
        self.feeder.create_subscription(DiagnosticArray, '/diagnostics', self.diagnostics.append,
                                        DIAGNOSTICS_QOS)
        self.feeder.create_subscription(DriverProfile, 'driver_profile', self.profiles.append,
                                        PROFILE_QOS)
        self.feeder.create_subscription(DriverProfile, 'driver_profile/window',
                                        self.window_profiles.append, PROFILE_QOS)
        self.feeder.create_subscription(EstimatorStatus, 'estimator/status', self.status.append,
                                        PROFILE_QOS)
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)
        self.executor.add_node(self.feeder)
        assert self.spin_until(lambda: all(p.get_subscription_count() > 0
                                           for p in self.pubs.values()), 5.0)

    def spin_until(self, condition, timeout):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if condition():
                return True
            self.executor.spin_once(timeout_sec=0.01)
        return condition()

    def received(self):
        return sum(self.node.counters()['received'].values())

    def publish(self, signal, stamp_ns, value):
        msg = ScalarStamped()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), 10 ** 9)
        msg.value = float(value)
        self.pubs[signal].publish(msg)

    def send(self, messages, chunk=200):
        """Publish ``(signal, stamp_ns, value)`` in chunks, waiting until each arrived."""
        for start in range(0, len(messages), chunk):
            before = self.received()
            part = messages[start:start + chunk]
            for signal, stamp, value in part:
                self.publish(signal, stamp, value)
            assert self.spin_until(lambda: self.received() >= before + len(part), 10.0), \
                'samples lost in transport'

    def diagnostic(self, suffix):
        """Latest status named 'estimator: <suffix>' as (level, message, values)."""
        for array in reversed(self.diagnostics):
            for status in array.status:
                if status.name == f'estimator: {suffix}':
                    values = {kv.key: kv.value for kv in status.values}
                    return status.level, status.message, values
        return None

    def fresh_diagnostic(self, suffix, condition, timeout=5.0):
        """Spin until a diagnostic 'estimator: <suffix>' satisfies ``condition``."""
        def check():
            found = self.diagnostic(suffix)
            return found is not None and condition(*found)
        assert self.spin_until(check, timeout), self.diagnostic(suffix)
        return self.diagnostic(suffix)

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self.feeder.destroy_node()


def rows_messages(rows, offset_ns=0, rng=None):
    """Make the messages of simulated rows, topics in random order within each step."""
    messages = []
    for row in rows:
        signals = list(SIGNAL_TOPICS)
        if rng is not None:
            signals = [signals[i] for i in rng.permutation(4)]
        for signal in signals:
            messages.append((signal, offset_ns + row.index * DT_NS, getattr(row, signal)))
    return messages


@pytest.mark.parametrize('method, isolation', [('closed-loop', 'process'),
                                               ('thesis', 'thread')])
def test_node_fit_equals_offline_fit_of_the_same_window(context, method, isolation):
    rows = simulated_rows(10.0)
    # the window's own fit on driver_profile (accumulate, the default, would pool it)
    harness = Harness(context, window_s=10.0, hop_s=10.0, seed=3, method=method,
                      fit_isolation=isolation, accumulate=False, **FAST_GA)
    assert (harness.node._fit_process is not None) == (isolation == 'process')
    try:
        harness.send(rows_messages(rows, rng=np.random.default_rng(1)))
        # 30 s for the fit; a process on a machine whose numba cache is cold compiles first
        assert harness.spin_until(lambda: harness.profiles, 120.0)
        assert harness.spin_until(lambda: harness.status[-1].state
                                  == EstimatorStatus.STATE_PUBLISHED, 5.0)
    finally:
        harness.close()
    (profile,) = harness.profiles
    # the node's defaults: the window's initial state is estimated
    offline = fit(table_of(rows), FitSettings(method=method, seed=3, dt=0.01,
                                              initial_state='estimate', observer_draws=0,
                                              disturbances=DisturbancePrior(moment_std=0.0),
                                              **FAST_GA))
    assert profile.fit_kind == DriverProfile.FIT_GLOBAL and offline.kind == 'global'
    assert profile.kind == DriverProfile.KIND_WINDOW and profile.accumulated_windows == 1
    assert profile.method == method
    assert list(profile.parameter_names) == list(offline.parameter_names)
    # The GA is bit-for-bit deterministic for a seed, MINPACK only up to rounding (it
    # depends on memory alignment, see steer_estimator.lm): compare what the data
    # determine, tightly; K_p, K_c, K_r lie on the unidentifiable direction.
    values = dict(zip(profile.parameter_names, profile.values))
    for name in ('T_I', 'T_L', 'tau_p'):
        assert values[name] == pytest.approx(offline.parameters[name], rel=1e-6)
    assert profile.vaf_torque == pytest.approx(offline.vaf['torque'], abs=1e-6)
    if method == 'thesis':
        assert profile.vaf_wheel_angle == pytest.approx(offline.vaf['wheel_angle'], abs=1e-6)
        assert profile.identified_output == 'both'
        assert math.isnan(profile.vaf_closed_loop_wheel_angle)
    else:
        # the wheel angle is the closed-loop method's input: its VAF is the closed loop's
        assert math.isnan(profile.vaf_wheel_angle) and profile.identified_output == 'torque'
        assert profile.vaf_closed_loop_wheel_angle == pytest.approx(
            offline.vaf_closed_loop['wheel_angle'], abs=1e-6)
        assert profile.std_inflation == pytest.approx(offline.std_inflation, rel=1e-9)
    assert list(profile.combination_names) == ['G*K_p', 'G*K_c', 'K_t']
    assert list(profile.combination_values) == pytest.approx(
        [c['value'] for c in offline.combinations], rel=1e-6)
    # the message: source, flags, NaN standard errors where unidentifiable, the window
    assert profile.source == DriverProfile.SOURCE_ESTIMATE and profile.model == 'full'
    flagged = [n for n, u in zip(profile.parameter_names, profile.unidentifiable) if u]
    assert flagged == offline.identifiability.unidentifiable_names
    assert set(flagged) >= {'K_p', 'K_c'}
    for name, std in zip(profile.parameter_names, profile.standard_errors):
        assert math.isnan(std) == (offline.std[name] is None)
    assert profile.sample_count == 1000 and profile.excitation_ok
    assert (profile.window_start.sec, profile.window_start.nanosec) == (0, 0)
    assert (profile.window_end.sec, profile.window_end.nanosec) == (9, 990_000_000)
    assert profile.header.stamp == profile.window_end
    assert profile.fit_wall_time > 0


@pytest.mark.parametrize('accumulate', [False, None])
def test_a_window_that_does_not_determine_the_driver_is_refused(context, accumulate):
    # 10 s of a relaxed driver with remnant at a third of the torque: the closed-loop
    # fit's standard errors are too large to be a profile; status and diagnostics say so.
    # accumulate false: nothing on driver_profile.  The default (accumulate): a window
    # refused only because it does not determine a quantity still goes into the pool with
    # what it does determine (steer_estimator.accumulate), and the pool is published --
    # on driver_profile, not on driver_profile/window
    from steer_model.datasets import remnant_drive
    run, _ = remnant_drive('relaxed', 0.3, 0.0, 'curvy-road', duration=12.0, seed=6)
    given = {} if accumulate is None else {'accumulate': accumulate}
    harness = Harness(context, window_s=11.0, hop_s=11.0, **given, **FAST_GA)
    try:
        messages = []
        for k in range(len(run)):
            for signal in SIGNAL_TOPICS:
                messages.append((signal, k * DT_NS, float(getattr(run, signal)[k])))
        harness.send(messages)
        assert harness.spin_until(lambda: harness.node.counters()['fits_rejected'] == 1, 30.0)
        level, message, _ = harness.fresh_diagnostic(
            'fit', lambda level, message, values: values['fits_rejected'] == '1')
        assert level == DiagnosticStatus.WARN and 'does not determine the driver' in message
        assert harness.spin_until(lambda: harness.status and harness.status[-1].state
                                  == EstimatorStatus.STATE_REJECTED, 2.0)
        assert 'does not determine the driver' in harness.status[-1].message
        if accumulate is False:
            assert harness.profiles == []
        else:
            assert harness.spin_until(lambda: harness.profiles, 5.0)
            (profile,) = harness.profiles
            assert profile.kind == DriverProfile.KIND_ACCUMULATED
            assert profile.accumulated_windows == 1
            assert 'published' in harness.status[-1].message   # "...; accumulated ... published"
        assert harness.window_profiles == []
    finally:
        harness.close()


def test_bad_inputs_give_diagnostics_and_no_exception(context):
    harness = Harness(context, window_s=30.0, tolerance_s=0.5, restart_threshold_s=1.0)
    try:
        messages = []
        for k in range(300):
            if 150 <= k < 170:                           # a 0.2 s gap in every signal
                continue
            for signal in SIGNAL_TOPICS:
                if signal == 'lateral_error' and k == 30:
                    continue                             # sent later, out of order
                value = 0.1
                if k == 10 and signal == 'torque':
                    value = float('nan')
                if k == 11 and signal == 'wheel_angle':
                    value = float('inf')
                messages.append((signal, k * DT_NS, value))
            if k == 20:
                messages.append(('curvature', 20 * DT_NS, 0.1))          # duplicate
            if k == 35:
                messages.append(('lateral_error', 30 * DT_NS, 0.1))      # out of order
            if k == 50:
                messages += [('torque', 50 * DT_NS + 2_000_000, 0.1),    # burst
                             ('torque', 50 * DT_NS + 3_000_000, 0.1)]
            if k == 250:
                messages.append(('wheel_angle', 170 * DT_NS, 0.1))       # 0.8 s late
        # the source restarts: time goes back to 0
        messages += [(signal, k * DT_NS, 0.1) for k in range(20) for signal in SIGNAL_TOPICS]
        harness.send(messages)
        counters = harness.node.counters()
        assert counters['nonfinite'] == {'curvature': 0, 'lateral_error': 0, 'torque': 1,
                                         'wheel_angle': 1, 'speed': 0, 'yaw_rate': 0,
                                         'heading_error': 0, 'lateral_acceleration': 0}
        assert counters['duplicates'] == 1 and counters['bursts'] == 2
        assert counters['out_of_order'] == 1 and counters['late'] == 1
        assert counters['gaps'] == 1 and counters['restarts'] == 1
        level, message, values = harness.fresh_diagnostic(
            'input', lambda level, message, values: values['restart_resets'] == '1')
        assert values['rejected_nonfinite'] == '2'
        assert values['duplicates'] == '1' and values['bursts'] == '2'
        assert values['out_of_order'] == '1' and values['dropped_late'] == '1'
        assert values['gaps'] == '1' and values['gap_steps'] == '20'
        assert values['missing_topics'] == 'none'
        for topic in SIGNAL_TOPICS.values():
            assert int(values[f'{topic} received']) > 0
        seen = ' '.join(m for array in harness.diagnostics for s in array.status
                        for m in [s.message] if s.name == 'estimator: input')
        assert 'time went backwards' in seen and 'non-finite' in seen
        assert any(s.level == DiagnosticStatus.WARN for a in harness.diagnostics
                   for s in a.status if s.name == 'estimator: input')
        # still alive: new samples are taken
        before = harness.received()
        harness.send([(s, (20 + k) * DT_NS, 0.2) for k in range(5) for s in SIGNAL_TOPICS])
        assert harness.received() == before + 20
    finally:
        harness.close()


def test_a_topic_that_never_arrives_is_named(context):
    harness = Harness(context, topic_timeout_s=0.5, diagnostics_period_s=0.2)
    try:
        harness.send([(s, k * DT_NS, 0.1) for k in range(50)
                      for s in ('curvature', 'lateral_error', 'torque')])
        level, message, values = harness.fresh_diagnostic(
            'input', lambda level, message, values: level == DiagnosticStatus.ERROR)
        assert 'steering/wheel_angle' in message and 'never received' in message
        assert values['missing_topics'] == 'steering/wheel_angle (never received)'
        assert harness.node.counters()['windows'] == 0
    finally:
        harness.close()


def test_an_exception_inside_a_fit_is_an_error_diagnostic(context, monkeypatch):
    rows = simulated_rows(8.0)
    # in a thread: the engine replaced here is the one that runs (a child process has its own)
    harness = Harness(context, window_s=6.0, hop_s=1.0, diagnostics_period_s=0.2,
                      fit_isolation='thread', **FAST_GA)
    calls = []

    def broken_fit(*args, **kwargs):
        calls.append(1)
        raise RuntimeError('boom in the engine')

    monkeypatch.setattr(estimator_node, 'fit', broken_fit)
    try:
        harness.send(rows_messages(rows[:650]))
        level, message, values = harness.fresh_diagnostic(
            'fit', lambda level, message, values: level == DiagnosticStatus.ERROR, 10.0)
        assert 'boom in the engine' in message and values['fit_errors'] == '1'
        assert harness.spin_until(lambda: harness.status[-1].state
                                  == EstimatorStatus.STATE_REJECTED, 5.0)
        assert 'boom in the engine' in harness.status[-1].message
        # the node keeps running and fits again once the engine works
        monkeypatch.setattr(estimator_node, 'fit', fit)
        harness.send(rows_messages(rows[650:710]))
        assert harness.spin_until(lambda: harness.profiles, 30.0)
        harness.fresh_diagnostic('fit', lambda level, message, values:
                                 level == DiagnosticStatus.OK and values['fits_done'] == '2')
    finally:
        harness.close()
    assert calls == [1]


def test_a_fit_process_that_dies_is_started_again_and_the_node_keeps_fitting(context):
    import signal
    rows = simulated_rows(8.0)
    harness = Harness(context, window_s=6.0, hop_s=1.0, **FAST_GA)
    try:
        fit_process = harness.node._fit_process
        harness.send(rows_messages(rows[:610]))
        assert harness.spin_until(lambda: harness.profiles, 30.0)
        first = fit_process.pid
        assert first is not None and first != os.getpid() and fit_process.starts == 1
        os.kill(first, signal.SIGKILL)
        harness.send(rows_messages(rows[610:720]))
        assert harness.spin_until(lambda: len(harness.profiles) >= 2, 30.0)
        assert fit_process.starts == 2 and fit_process.pid not in (None, first)
        assert harness.node.counters()['fit_errors'] == 0
    finally:
        harness.close()
    # destroying the node stops its fit process
    assert fit_process.pid is None


def test_windows_failing_excitation_or_min_vaf_are_rejected_with_the_reason(context):
    harness = Harness(context, window_s=6.0, hop_s=6.0, **FAST_GA)
    try:
        # constant inputs: not persistently exciting
        rng = np.random.default_rng(0)
        messages = []
        for k in range(610):
            messages += [('curvature', k * DT_NS, 0.0), ('lateral_error', k * DT_NS, 0.1),
                         ('torque', k * DT_NS, float(rng.normal())),
                         ('wheel_angle', k * DT_NS, float(rng.normal()))]
        harness.send(messages)
        assert harness.spin_until(
            lambda: harness.node.counters()['fits_rejected'] == 1, 20.0)
        level, message, values = harness.fresh_diagnostic(
            'fit', lambda level, message, values: values['fits_rejected'] == '1')
        assert level == DiagnosticStatus.WARN and 'insufficient excitation' in message
        assert harness.spin_until(lambda: harness.status and harness.status[-1].state
                                  == EstimatorStatus.STATE_REJECTED, 2.0)
        assert 'excitation' in harness.status[-1].message
        assert harness.profiles == []
    finally:
        harness.close()


def test_min_vaf_rejects_and_nothing_is_published(context):
    rows = simulated_rows(7.0)
    harness = Harness(context, window_s=6.0, hop_s=6.0, min_vaf=100.0, **FAST_GA)
    try:
        harness.send(rows_messages(rows))
        assert harness.spin_until(lambda: harness.node.counters()['fits_rejected'] == 1, 20.0)
        level, message, values = harness.fresh_diagnostic(
            'fit', lambda level, message, values: values['fits_rejected'] == '1')
        assert 'below min_vaf 100' in message and level == DiagnosticStatus.WARN
        assert harness.profiles == []
    finally:
        harness.close()


@pytest.mark.parametrize('param, reason', [
    (Parameter('window_s', value=0.0), 'window_s must be positive'),
    (Parameter('window_s', value=-5.0), 'window_s must be positive'),
    (Parameter('window_s', value=1000.0), 'exceeds the maximum'),
    (Parameter('hop_s', value=40.0), 'must not exceed window_s'),
    (Parameter('hop_s', value=0.0), 'hop_s must be positive'),
    (Parameter('model', value='huge'), 'unknown model'),
    (Parameter('output', value='speed'), 'unknown output'),
    (Parameter('population', value=1), 'population must be at least 2'),
    (Parameter('population', value=-1), 'out of range'),
    (Parameter('method', value='magic'), 'unknown method'),
    (Parameter('fit_strategy', value='sometimes'), 'unknown fit_strategy'),
    (Parameter('engine_options', value='method=thesis'), 'unknown or reserved'),
    (Parameter('min_vaf', value=120.0), 'out of range'),
    (Parameter('rate_hz', value=50.0), 'read-only'),
    (Parameter('engine_options', value='foo=1'), 'unknown or reserved'),
    (Parameter('engine_options', value='ga_decimation=0'), 'ga_decimation must be at least 1'),
    (Parameter('model', value=3), 'type'),
    (Parameter('initial_state', value='guess'), 'unknown initial_state'),
    (Parameter('engine_options', value='initial_state=zero'), 'unknown or reserved'),
    (Parameter('refit_residual_ratio', value=-1.0), 'out of range'),
    (Parameter('block_s', value=700.0), 'out of range'),
    (Parameter('score_alpha', value=0.9), 'out of range'),
    (Parameter('score_min_pool_s', value=-1.0), 'out of range'),
])
def test_parameter_validation_rejects_bad_values(context, param, reason):
    node = EstimatorNode(context=context)
    try:
        old = node.get_parameter(param.name).value
        (result,) = node.set_parameters([param])
        assert not result.successful
        assert reason in result.reason, result.reason
        assert node.get_parameter(param.name).value == old
        # a window shorter than the engine accepts (with a hop that fits it)
        result = node.set_parameters_atomically([Parameter('window_s', value=3.0),
                                                 Parameter('hop_s', value=1.0)])
        assert not result.successful and 'min_duration' in result.reason
        assert node._window.config.window_s == 30.0 and node._window.config.hop_s == 5.0
    finally:
        node.destroy_node()


def test_the_score_test_s_alpha_and_young_pool_are_parameters(context):
    node = EstimatorNode(context=context)
    try:
        from steer_estimator.online import OnlineConfig
        assert node._core.config.score_alpha == OnlineConfig().score_alpha
        result = node.set_parameters_atomically([Parameter('score_alpha', value=1e-6),
                                                 Parameter('score_min_pool_s', value=120.0)])
        assert result.successful, result.reason
        accumulator = node._core.config.accumulator_config
        assert (accumulator.score_alpha, accumulator.score_min_pool_s) == (1e-6, 120.0)
    finally:
        node.destroy_node()


def test_parameters_change_at_run_time_atomically(context):
    node = EstimatorNode(context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        # nothing half-applied: a valid window with a hop longer than it
        result = node.set_parameters_atomically([Parameter('window_s', value=10.0),
                                                 Parameter('hop_s', value=20.0)])
        assert not result.successful and 'must not exceed' in result.reason
        assert node.get_parameter('window_s').value == 30.0
        assert node._window.config.window_s == 30.0
        # an integer (what `ros2 param set /estimator window_s 20` sends) is taken as 20.0
        (result,) = node.set_parameters([Parameter('window_s', value=20)])
        assert result.successful
        assert node.get_parameter('window_s').value == 20.0
        assert node._window.config.window_s == 20.0
        # through the parameter service, as `ros2 param set` does
        client = AsyncParameterClient(node, 'estimator')
        assert client.wait_for_services(5.0)
        future = client.set_parameters([Parameter('window_s', value=25)])
        executor.spin_until_future_complete(future, timeout_sec=5.0)
        assert future.result().results[0].successful
        assert node._window.config.window_s == 25.0
        future = client.set_parameters([Parameter('hop_s', value=50.0)])
        executor.spin_until_future_complete(future, timeout_sec=5.0)
        (answer,) = future.result().results
        assert not answer.successful and 'must not exceed' in answer.reason
        # model and GA settings apply to the next fit
        (result,) = node.set_parameters([Parameter('model', value='simplified')])
        assert result.successful and node._settings.model == 'simplified'
        assert node._policy.plan() == ('global', None, None)
        (result,) = node.set_parameters([Parameter('engine_options', value='ga_decimation=1')])
        assert result.successful and node._settings.ga_decimation == 1
        # the pool's blocks reach the core
        (result,) = node.set_parameters([Parameter('block_s', value=120.0)])
        assert result.successful and node._core.config.block_s == 120.0
    finally:
        executor.shutdown()
        node.destroy_node()


@pytest.mark.parametrize('parameters, reason', [
    ({'model': 'nope'}, 'unknown model'),
    ({'window_s': 10.0, 'hop_s': 20.0}, 'must not exceed'),
    ({'engine_options': 'population=5'}, 'unknown or reserved'),
    ({'fit_isolation': 'fork'}, 'process or thread'),
])
def test_invalid_start_parameters_raise_with_the_reason(context, parameters, reason):
    with pytest.raises(EstimatorConfigError, match=reason):
        EstimatorNode(context=context, parameter_overrides=[
            Parameter(k, value=v) for k, v in parameters.items()])


def test_command_line_integers_are_taken_for_doubles(context):
    node = EstimatorNode(context=context, cli_args=['--ros-args', '-p', 'window_s:=20',
                                                    '-p', 'hop_s:=4'])
    try:
        assert node.get_parameter('window_s').value == 20.0
        assert node._window.config.hop_s == 4.0
    finally:
        node.destroy_node()


def test_main_exits_cleanly_and_non_zero_on_a_bad_configuration(monkeypatch):
    with domains.domain_id() as domain_id:
        monkeypatch.setenv('ROS_DOMAIN_ID', str(domain_id))
        assert main(['estimator', '--ros-args', '-p', 'model:=nope']) == 1
        codes = []
        thread = threading.Thread(target=lambda: codes.append(
            main(['estimator', '--ros-args', '-p', 'window_s:=20', '--log-level', 'warn'])))
        thread.start()
        time.sleep(1.5)
        rclpy.try_shutdown()          # as Ctrl-C does
        thread.join(10.0)
        assert codes == [0]


def result(kind, vaf_torque, vaf_wheel=None, output='both', stable=True, method='thesis',
           refusal=None):
    """Make a stand-in for a FitResult: what FitPolicy looks at."""
    vaf_wheel = vaf_torque if vaf_wheel is None else vaf_wheel
    return SimpleNamespace(kind=kind, output=output, stable=stable, max_real_eigenvalue=-0.3,
                           vaf={'torque': vaf_torque, 'wheel_angle': vaf_wheel},
                           parameters={'K_p': 1.0}, method=method, refusal=refusal)


def test_fit_policy_global_first_then_warm_refit_on_vaf_loss():
    policy = FitPolicy(min_vaf=90.0, refit_vaf_drop=5.0, refit_residual_ratio=10.0)
    assert policy.plan() == ('global', None, None)
    first = result('global', 99.99, 100.0)
    assert policy.judge(first) is None
    policy.accepted(first)
    assert policy.plan() == ('warm_start', first, None)   # its parameters (and noise model)
    assert policy.refit_reason(result('warm_start', 99.95)) is None   # 0.05 % vs floor 0.1 %
    assert 'times the last accepted' in policy.refit_reason(result('warm_start', 97.9))
    assert 'below min_vaf' in policy.refit_reason(result('warm_start', 85.0))
    assert policy.refit_reason(result('global', 50.0)) is None   # only warm starts are redone
    # noisy data: the VAF-drop test
    noisy = FitPolicy(min_vaf=40.0, refit_vaf_drop=5.0, refit_residual_ratio=10.0)
    noisy.accepted(result('global', 60.0))
    assert noisy.refit_reason(result('warm_start', 57.0)) is None
    assert 'dropped' in noisy.refit_reason(result('warm_start', 54.0))
    # both outputs: the lower VAF decides; unstable fits are rejected
    assert 'below min_vaf' in policy.judge(result('global', 99.0, 80.0))
    assert 'unstable' in policy.judge(result('global', 99.0, stable=False))
    assert policy.judge(result('warm_start', 80.0, 99.0, output='wheel_angle')) is None
    # the closed-loop method: the torque decides (the wheel angle is its input), and
    # the engine's refusals are rejections
    closed = FitPolicy(min_vaf=50.0)
    assert closed.judge(result('global', 80.0, None, method='closed-loop')) is None
    assert 'below min_vaf' in closed.judge(result('global', 45.0, None, method='closed-loop'))
    assert closed.judge(result('global', 80.0, None, method='closed-loop',
                               refusal='far from white')) == 'far from white'
    # a refused warm start (e.g. stuck in the previous driver's basin) is redone globally
    closed.accepted(result('global', 80.0, None, method='closed-loop'))
    assert 'warm start refused (not determined)' == closed.refit_reason(
        result('warm_start', 80.0, None, method='closed-loop', refusal='not determined'))
    # a rejected global refit makes the next fit global; a reset too
    policy.rejected(result('global', 80.0))
    assert policy.plan() == ('global', None, None)
    policy.accepted(first)
    policy.reset('model changed')
    assert policy.plan() == ('global', None, None) and policy.last is None
    # without warm starts: global fits that also start from the last estimate
    hinted = FitPolicy(warm_start=False)
    hinted.accepted(first)
    assert hinted.plan() == ('global', None, first)


# ---------------------------------------------------------------------------- faults (wiring)
# The faults themselves, systematically and without ROS: test_faults.py.  Here: that the
# node passes them through -- wall-clock silence of a topic, the source's and the node's
# clocks switching.
def test_a_topic_that_stops_and_returns_is_named_and_the_node_fits_again(context):
    rows = simulated_rows(14.0, scenario='curvy-road')
    harness = Harness(context, window_s=6.0, hop_s=6.0, topic_timeout_s=0.5,
                      diagnostics_period_s=0.2, **FAST_GA)
    try:
        harness.send(rows_messages(rows[:300]))
        # torque stops for 1 s of samples, sent over more than topic_timeout_s of wall time
        others = [m for m in rows_messages(rows[300:400]) if m[0] != 'torque']
        for start in range(0, len(others), 30):
            harness.send(others[start:start + 30])
            harness.spin_until(lambda: False, 0.08)
        level, message, values = harness.fresh_diagnostic(
            'input', lambda level, message, values: message == 'stopped: steering/torque')
        assert level == DiagnosticStatus.WARN
        assert values['missing_topics'].startswith('steering/torque (no sample for')
        harness.send(rows_messages(rows[400:]))
        assert harness.spin_until(lambda: harness.profiles, 30.0)
        seen = [s.message for a in harness.diagnostics for s in a.status
                if s.name == 'estimator: input']
        assert any(m.endswith('1 gap') for m in seen[seen.index(message):]), seen
        counters = harness.node.counters()
        assert counters['received']['torque'] == len(rows) - 100
        assert counters['gaps'] == 1 and counters['gap_steps'] == 100
        assert counters['gap_windows'] == 1
        (profile,) = harness.profiles
        assert (profile.window_start.sec, profile.window_start.nanosec) == (6, 0)
    finally:
        harness.close()


def test_the_sources_and_the_nodes_clocks_switching_between_wall_and_sim_time(context):
    from rosgraph_msgs.msg import Clock
    WALL_EPOCH_NS = 1_717_200_000 * 10 ** 9     # 2024-06-01T00:00:00Z (as steer_bringup.faults)
    rows = simulated_rows(21.0, scenario='curvy-road')
    harness = Harness(context, window_s=6.0, hop_s=6.0, diagnostics_period_s=0.2, **FAST_GA)
    clock_pub = harness.feeder.create_publisher(Clock, '/clock', 10)
    wall_s = WALL_EPOCH_NS // 10 ** 9
    try:
        # the source on wall time
        harness.send(rows_messages(rows[:800], offset_ns=WALL_EPOCH_NS))
        assert harness.spin_until(lambda: len(harness.profiles) == 1, 30.0)
        assert harness.profiles[0].window_start.sec == wall_s
        # the node and the source switch to simulated time (/clock at 100 s)
        (result,) = harness.node.set_parameters([Parameter('use_sim_time', value=True)])
        assert result.successful
        clock = Clock()
        clock.clock.sec = 100

        def clock_arrived():
            clock_pub.publish(clock)
            return harness.node.get_clock().now().nanoseconds == 100 * 10 ** 9
        assert harness.spin_until(clock_arrived, 5.0)
        harness.send(rows_messages(rows[800:1500]))
        assert harness.spin_until(lambda: len(harness.profiles) == 2, 30.0)
        assert (harness.profiles[1].window_start.sec,
                harness.profiles[1].window_start.nanosec) == (8, 0)
        level, message, values = harness.fresh_diagnostic(
            'input', lambda level, message, values: values['restart_resets'] == '1')
        seen = [s.message for a in harness.diagnostics for s in a.status
                if s.name == 'estimator: input']
        assert any('time went backwards: buffer reset (1 restart(s))' in m for m in seen)
        # the diagnostics run on the steady clock while /clock stands still; the status
        # is stamped with the node's (simulated) time
        count = len(harness.diagnostics)
        assert harness.spin_until(lambda: len(harness.diagnostics) >= count + 3, 5.0)
        assert harness.status[-1].header.stamp.sec == 100
        # back to wall time: the stamps jump forward by 54 years
        (result,) = harness.node.set_parameters([Parameter('use_sim_time', value=False)])
        assert result.successful
        harness.send(rows_messages(rows[1500:], offset_ns=WALL_EPOCH_NS))
        assert harness.spin_until(lambda: len(harness.profiles) == 3, 30.0)
        assert harness.profiles[2].window_start.sec == wall_s + 15
        harness.fresh_diagnostic(
            'input', lambda level, message, values: values['forward_jump_resets'] == '1')
        seen = [s.message for a in harness.diagnostics for s in a.status
                if s.name == 'estimator: input']
        assert any('time jumped forward: buffer reset (1 jump(s))' in m for m in seen)
        counters = harness.node.counters()
        assert counters['restarts'] == 1 and counters['forward_jumps'] == 1
        assert counters['gaps'] == 0 and counters['skipped_windows'] == 0
        assert counters['fit_errors'] == 0
        assert harness.status[-1].header.stamp.sec > wall_s
    finally:
        harness.close()


def _seconds(stamp):
    return stamp.sec + stamp.nanosec * 1e-9


def _same(got, want):
    """Equal, NaN equal to NaN."""
    return (math.isnan(got) and math.isnan(want)) or got == pytest.approx(want, rel=1e-9)


def test_with_accumulate_the_node_publishes_what_steer_track_computes(context):
    """accumulate=true: driver_profile carries the pooled profile, the same as steer-track's.

    Its accumulation fields (accumulated_s, accumulated_windows, stint_start,
    the change test, driver_change) are steer-track's columns for the same
    samples; driver_profile/window carries each accepted window's own fit.
    """
    from steer_estimator.online import OnlineConfig
    from steer_estimator.track import track
    rows = simulated_rows(30.0, driver='smooth', remnant=0.05)
    config = OnlineConfig(window_s=10.0, hop_s=10.0, seed=3, yaw_moment_std=0.0,
                          engine_options=NEARLY_NOISE_FREE, **FAST_GA)
    table = track(table_of(rows), config)
    tracked = [r for r in table if r['kind'] == 'accumulated']
    windows = [r for r in table if r['kind'] == 'window' and r['published']]
    assert [r['windows'] for r in tracked] == [1, 2, 3]
    assert any(r['dof'] > 0 for r in tracked[1:])     # later windows were tested
    parameters = dict(window_s=10.0, hop_s=10.0, seed=3, accumulate=True,
                      fit_isolation='thread', **FAST_GA)
    harness = Harness(context, **parameters)
    try:
        for k in range(3):           # one window at a time: the node fits every hop
            harness.send(rows_messages(rows[1000 * k:1000 * (k + 1)]))
            assert harness.spin_until(lambda: len(harness.profiles) == k + 1, 60.0), k
        assert harness.spin_until(lambda: len(harness.window_profiles) == len(windows), 5.0)
        # the pool in the diagnostics
        _, _, values = harness.fresh_diagnostic(
            'fit', lambda level, message, values: values.get('accumulated_windows') == '3', 5.0)
        assert values['driver_changes'] == '0' and values['stint_start_s'] == '0.000'
        assert float(values['accumulated_since_s']) == pytest.approx(30.0, abs=0.05)
        status = [m.message for m in harness.status]
    finally:
        harness.close()
    assert any('accumulated profile of 20 s (2 windows; chi2 ' in m for m in status), status
    for profile, row in zip(harness.profiles, tracked):
        assert profile.kind == DriverProfile.KIND_ACCUMULATED
        assert _seconds(profile.window_end) == pytest.approx(row['t_end'], abs=1e-6)
        assert _seconds(profile.header.stamp) == pytest.approx(row['t_end'], abs=1e-6)
        assert list(profile.combination_values) == pytest.approx(
            [row[n] for n in profile.combination_names], rel=1e-6)
        assert list(profile.combination_standard_errors) == pytest.approx(
            [row[f'{n}_std'] for n in profile.combination_names], rel=1e-5)
        assert profile.window_start.sec == 0       # the stint began at the first window
        # the accumulation's fields are steer-track's columns
        assert profile.accumulated_s == pytest.approx(row['since_s'], rel=1e-12)
        assert profile.accumulated_windows == row['windows']
        assert _seconds(profile.stint_start) == pytest.approx(row['stint_start'], abs=1e-9)
        assert _same(profile.change_statistic, row['statistic'])
        assert _same(profile.change_threshold, row['threshold'])
        assert profile.change_dof == row['dof']
        assert profile.driver_change is False and row['change'] is False
    # driver_profile/window: each accepted window's own fit, with its test against the pool
    assert windows and len(harness.window_profiles) == len(windows)
    for profile, row in zip(harness.window_profiles, windows):
        assert profile.kind == DriverProfile.KIND_WINDOW
        assert _seconds(profile.header.stamp) == pytest.approx(row['t_end'], abs=1e-6)
        assert _seconds(profile.window_end) == pytest.approx(row['t_end'], abs=1e-6)
        assert list(profile.combination_values) == pytest.approx(
            [row[n] for n in profile.combination_names], rel=1e-6)
        assert profile.accumulated_s == pytest.approx(row['since_s'], rel=1e-12)
        assert profile.accumulated_windows == 1
        assert (profile.stint_start.sec, profile.stint_start.nanosec) == (
            profile.window_start.sec, profile.window_start.nanosec)
        assert _same(profile.change_statistic, row['statistic'])
        assert profile.change_dof == row['dof'] and not profile.driver_change
    # the pool narrows: three windows know G*K_p better than the first alone
    first, last = harness.profiles[0], harness.profiles[-1]
    assert last.combination_standard_errors[0] < first.combination_standard_errors[0]


def test_the_default_node_publishes_the_accumulated_profile_and_each_window_fit(context):
    """No ``accumulate`` given: driver_profile carries the pool, driver_profile/window the fits.

    Three windows of one driver, each accepted and consistent with the pool
    (steer-track on the same samples: chi2 15.9 and 1.9 against thresholds
    near 20): three accumulated profiles (one, two, three windows pooled,
    the stint from the first window's start) on driver_profile, three window
    fits (kind window, one window each) on driver_profile/window; the first
    pool is the first window's fit.  The parameter's default is the core's
    (OnlineConfig), so steer-track, the soak and the node agree.
    """
    from steer_estimator.online import OnlineConfig
    rows = simulated_rows(30.0, driver='smooth', remnant=0.02)
    harness = Harness(context, window_s=10.0, hop_s=10.0, seed=3, fit_isolation='thread',
                      **FAST_GA)
    try:
        assert harness.node.get_parameter('accumulate').value is True
        assert OnlineConfig().accumulate is True
        for k in range(3):           # one window at a time: the node fits every hop
            harness.send(rows_messages(rows[1000 * k:1000 * (k + 1)]))
            assert harness.spin_until(lambda: len(harness.profiles) == k + 1, 60.0), k
        assert harness.spin_until(lambda: len(harness.window_profiles) == 3, 5.0)
        _, _, values = harness.fresh_diagnostic(
            'fit', lambda level, message, values: values.get('accumulated_windows') == '3', 5.0)
        assert values['driver_changes'] == '0'
    finally:
        harness.close()
    assert [p.kind for p in harness.profiles] == [DriverProfile.KIND_ACCUMULATED] * 3
    assert [p.kind for p in harness.window_profiles] == [DriverProfile.KIND_WINDOW] * 3
    assert [p.accumulated_windows for p in harness.profiles] == [1, 2, 3]
    assert [p.accumulated_windows for p in harness.window_profiles] == [1, 1, 1]
    assert [p.accumulated_s for p in harness.profiles] == pytest.approx([10.0, 20.0, 30.0],
                                                                        abs=0.05)
    assert [p.window_start.sec for p in harness.profiles] == [0, 0, 0]          # the stint
    assert [p.window_start.sec for p in harness.window_profiles] == [0, 10, 20]  # each window
    for profile, window in zip(harness.profiles, harness.window_profiles):
        assert profile.window_end == window.window_end
    # one window pooled is that window's fit; three know G*K_p better than the first
    first, window = harness.profiles[0], harness.window_profiles[0]
    assert list(first.combination_values) == pytest.approx(list(window.combination_values),
                                                           rel=1e-9)
    assert harness.profiles[-1].combination_standard_errors[0] < \
        first.combination_standard_errors[0]
