# In-process tests of the simulator node: private rclpy Context, free domain id.
import math
import os
import time

from steer_common import domains
import numpy as np
import pytest
import rclpy
from rcl_interfaces.msg import ParameterType
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rosgraph_msgs.msg import Clock
from steer_model.profiles import get_driver
from steer_msgs.msg import DriverProfile, ScalarStamped
from steer_common.qos import CLOCK_QOS, DIAGNOSTICS_QOS, PROFILE_QOS, SIGNAL_QOS
from steer_sim.simulation import (ClosedLoopSimulation, DEFAULT_WIND_LEVER_ARM,
                                  REALISTIC_NOISE, SimulationConfig)
from steer_sim.simulator_node import main, SIGNAL_TOPICS, SimulatorConfigError, SimulatorNode

from diagnostic_msgs.msg import DiagnosticArray  # noqa: I100 (ROS message package)

#: Timing-sensitive (lockstep rates and timeouts are wall-time measurements): ``make test`` runs
#: the tests marked ``serial`` alone, after the others (pytest.ini).
pytestmark = pytest.mark.serial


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


def make_simulator(ctx, **parameters):
    overrides = [Parameter(name, value=value) for name, value in parameters.items()]
    return SimulatorNode(context=ctx, parameter_overrides=overrides)


def spin_until(executor, condition, timeout):
    """Spin until ``condition()`` is true; return whether it became true."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        executor.spin_once(timeout_sec=0.01)
    return condition()


class Recorder:
    """A node recording the simulator's topics."""

    def __init__(self, ctx, clock=False, diagnostics=False):
        self.node = Node('recorder', context=ctx)
        self.samples = {field: [] for field in SIGNAL_TOPICS}
        for field, topic in SIGNAL_TOPICS.items():
            self.node.create_subscription(
                ScalarStamped, topic,
                lambda msg, field=field: self.samples[field].append(
                    (msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec, msg.value)),
                SIGNAL_QOS)
        self.truth = []
        self.node.create_subscription(DriverProfile, 'driver_profile/ground_truth',
                                      self.truth.append, PROFILE_QOS)
        self.clock = []
        if clock:
            self.node.create_subscription(
                Clock, '/clock',
                lambda m: self.clock.append(m.clock.sec * 10 ** 9 + m.clock.nanosec), CLOCK_QOS)
        self.diagnostics = []
        if diagnostics:
            self.node.create_subscription(DiagnosticArray, '/diagnostics',
                                          self.diagnostics.append, DIAGNOSTICS_QOS)

    def count(self):
        return min(len(v) for v in self.samples.values())

    def matched(self, simulator):
        """Whether every signal publisher has discovered this node's subscription."""
        return all(pub.get_subscription_count() > 0
                   for pub in simulator._signal_pubs.values())


def start(ctx, recorder, **parameters):
    """Create a simulator and an executor spinning it and the recorder."""
    sim = make_simulator(ctx, **parameters)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(recorder.node)
    executor.add_node(sim)
    return sim, executor


def reference_run(duration, **config):
    # the core with the node's defaults: a real car's sensor noise, wind ahead of the CG,
    # the speed from the scenario / vehicle
    config = dict(dict(noise=REALISTIC_NOISE, wind_lever_arm=DEFAULT_WIND_LEVER_ARM, speed=0.0),
                  **config)
    sim = ClosedLoopSimulation(SimulationConfig(duration=duration, **config))
    rows = []
    while not sim.done:
        rows.append(sim.step())
    return rows


def test_realtime_publishes_four_topics_at_rate(context):
    recorder = Recorder(context, diagnostics=True)
    sim, executor = start(context, recorder, rate_hz=100.0, scenario='curvy-road')
    try:
        assert spin_until(executor, lambda: recorder.matched(sim), 5.0)
        start_count = recorder.count()
        wall_start = time.monotonic()
        spin_until(executor, lambda: time.monotonic() - wall_start > 2.0, 3.0)
        wall = time.monotonic() - wall_start
        assert spin_until(executor, lambda: recorder.diagnostics, 2.0)
    finally:
        executor.shutdown()
        sim.destroy_node()
    received = recorder.count() - start_count
    # about 100 messages per wall second on each topic (real time, factor 1)
    assert 0.75 * 100 * wall < received < 1.25 * 100 * wall
    for field, samples in recorder.samples.items():
        stamps = [s for s, _ in samples]
        steps = {b - a for a, b in zip(stamps, stamps[1:])}
        # consecutive samples, stamps exactly 1/rate_hz apart (nothing lost in process)
        assert steps == {10_000_000}, field
        assert all(math.isfinite(v) for _, v in samples)
    # stamps start at the node clock at start
    assert abs(recorder.samples['torque'][0][0] * 1e-9 - time.time()) < 10.0
    # the message count matches the simulated time the stamps span
    for samples in recorder.samples.values():
        span = (samples[-1][0] - samples[0][0]) * 1e-9
        assert len(samples) == round(span * 100) + 1
    assert max(abs(v) for _, v in recorder.samples['lateral_error']) < 2.0
    assert max(abs(v) for _, v in recorder.samples['curvature']) <= 1 / 250 + 1e-12
    status = recorder.diagnostics[-1].status[0]
    values = {kv.key: kv.value for kv in status.values}
    assert values['driver'] == 'smooth' and values['assist_active'] == 'False'
    assert 70.0 < float(values['step_rate_hz']) < 130.0
    assert 0.7 < float(values['realtime_factor_achieved']) < 1.3


def test_afap_publishes_clock_exact_samples_and_finishes(context):
    recorder = Recorder(context, clock=True)
    follower = Node('follower', context=context,
                    parameter_overrides=[Parameter('use_sim_time', value=True)])
    sim, executor = start(context, recorder, realtime_factor=0.0, duration=6.0,
                          driver='tight', scenario='curvy-windy', seed=7, batch_size=20,
                          wait_for_subscribers=1)
    executor.add_node(follower)
    try:
        assert spin_until(executor, sim.finished.is_set, 20.0)
        assert spin_until(executor, lambda: recorder.count() >= 600, 2.0)
        assert sim.simulation.done and sim.simulation.index == 600
        # a use_sim_time node follows /clock
        assert spin_until(executor,
                          lambda: follower.get_clock().now().nanoseconds == 5_990_000_000, 2.0)
    finally:
        executor.shutdown()
        sim.destroy_node()
        follower.destroy_node()
    # every sample arrived, stamped with the simulated time from 0
    want = reference_run(6.0, driver='tight', scenario='curvy-windy', seed=7)
    for field, samples in recorder.samples.items():
        assert [s for s, _ in samples] == [i * 10_000_000 for i in range(600)], field
        assert [v for _, v in samples] == [getattr(w, field) for w in want], field
    assert recorder.clock and recorder.clock == sorted(recorder.clock)
    assert recorder.clock[-1] == 5_990_000_000


def test_ground_truth_reaches_a_late_subscriber(context):
    sim = make_simulator(context, driver='stiff', speed=20.0, realtime_factor=0.0,
                         duration=1.0)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(sim)
    try:
        assert spin_until(executor, sim.finished.is_set, 10.0)
        late = Recorder(context)
        executor.add_node(late.node)
        assert spin_until(executor, lambda: late.truth, 5.0)
    finally:
        executor.shutdown()
        sim.destroy_node()
    (truth,) = late.truth
    stiff = get_driver('stiff').values
    assert truth.source == DriverProfile.SOURCE_GROUND_TRUTH
    assert truth.fit_kind == DriverProfile.FIT_NONE and truth.model == 'full'
    assert list(truth.parameter_names) == list(stiff)
    assert list(truth.values) == list(stiff.values())
    G = stiff['K_r'] * 20.0 + stiff['K_t']
    assert list(truth.combination_names) == ['G*K_p', 'G*K_c', 'K_t']
    assert list(truth.combination_values) == pytest.approx(
        [G * stiff['K_p'], G * stiff['K_c'], stiff['K_t']])
    assert math.isnan(truth.vaf_torque) and truth.sample_count == 0


def test_switch_happens_at_switch_time_and_republishes_truth(context):
    recorder = Recorder(context)
    sim, executor = start(context, recorder, realtime_factor=0.0, duration=5.0,
                          scenario='curvy-road', switch_time=2.5, switch_driver='salvucci-gray',
                          batch_size=25,
                          wait_for_subscribers=1)
    try:
        assert spin_until(executor, lambda: sim.finished.is_set() and len(recorder.truth) >= 2
                          and recorder.count() >= 500, 20.0)
    finally:
        executor.shutdown()
        sim.destroy_node()
    before, after = recorder.truth
    assert list(before.values) == list(get_driver('smooth').values.values())
    assert after.model == 'salvucci-gray' and list(after.values) == []
    assert after.window_start.sec == 2 and after.window_start.nanosec == 500_000_000
    # the published torque is the core's, switch included, sample for sample
    want = reference_run(5.0, scenario='curvy-road', switch_time=2.5,
                         switch_driver='salvucci-gray')
    assert [v for _, v in recorder.samples['torque']] == [w.torque for w in want]


def test_assist_torque_changes_wheel_angle_and_expires(context):
    recorder = Recorder(context, diagnostics=True)
    controller = Node('controller', context=context)
    assist_pub = controller.create_publisher(ScalarStamped, 'steering/assist_torque', 10)
    sim, executor = start(context, recorder, realtime_factor=0.0, batch_size=2,
                          scenario='curvy-road', assist_timeout=0.1,
                          wait_for_subscribers=1)
    executor.add_node(controller)

    def push():
        if recorder.count() < 150:  # assist during the first ~1.5 s of simulated time
            msg = ScalarStamped()
            msg.value = 2.0
            assist_pub.publish(msg)

    controller.create_timer(0.01, push)
    try:
        assert spin_until(executor, lambda: sim.simulation.assist_active(), 10.0)
        assert spin_until(executor, lambda: recorder.count() >= 400, 20.0)
        assert not sim.simulation.assist_active()
        assert sim.simulation.assist_expired and sim.simulation.assist_expirations >= 1
        assert spin_until(executor, lambda: any(
            {kv.key: kv.value for kv in d.status[0].values}['assist_expired'] == 'True'
            for d in recorder.diagnostics), 3.0)
    finally:
        executor.shutdown()
        sim.destroy_node()
        controller.destroy_node()
    want = reference_run(4.0, scenario='curvy-road')
    got = recorder.samples['wheel_angle']
    deviation = [v - want[s // 10_000_000].wheel_angle for s, v in got[:400]]
    # the positive assist torque turned the wheel to the left by a visible amount
    assert max(deviation) > 0.01


def test_parameter_validation_rejects_bad_values(context):
    sim = make_simulator(context, realtime_factor=0.0, duration=2.0, batch_size=5)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(sim)
    try:
        cases = [
            (Parameter('driver', value='nobody'), 'unknown driver'),
            (Parameter('driver', value='table-2-2'), 'unstable'),
            (Parameter('switch_driver', value='table-3-3-set-2'), 'unstable'),
            (Parameter('scenario', value='moon'), 'unknown scenario'),
            (Parameter('speed', value=45.0), 'unstable'),
            (Parameter('speed', value=-3.0), 'out of range'),
            (Parameter('rate_hz', value=-10.0), 'read-only'),
            (Parameter('seed', value=3), 'read-only'),
            (Parameter('remnant_std', value=-1.0), 'out of range'),
            (Parameter('speed', value=30), 'type'),
        ]
        for param, reason in cases:
            old = sim.get_parameter(param.name).value
            (result,) = sim.set_parameters([param])
            assert not result.successful, param.name
            assert reason in result.reason, (param.name, result.reason)
            assert sim.get_parameter(param.name).value == old
        # nothing half-applied: the valid driver is not taken with the unstable speed
        result = sim.set_parameters_atomically([Parameter('driver', value='tight'),
                                                Parameter('speed', value=45.0)])
        assert not result.successful
        assert sim.get_parameter('driver').value == 'smooth'
        assert sim.simulation.driver_text == 'smooth' and sim.simulation.vehicle.V_x == 25.0

        # through the parameter service, as `ros2 param set /simulator driver ...` does
        client = AsyncParameterClient(sim, 'simulator')
        assert client.wait_for_services(5.0)
        future = client.set_parameters([Parameter('driver', value='table-2-2')])
        executor.spin_until_future_complete(future, timeout_sec=5.0)
        (result,) = future.result().results
        assert not result.successful and 'unstable' in result.reason
        future = client.set_parameters([Parameter('driver', value='relaxed')])
        executor.spin_until_future_complete(future, timeout_sec=5.0)
        assert future.result().results[0].successful
        assert sim.simulation.driver_text == 'relaxed'
        future = client.get_parameters(['driver'])
        executor.spin_until_future_complete(future, timeout_sec=5.0)
        value = future.result().values[0]
        assert value.type == ParameterType.PARAMETER_STRING and value.string_value == 'relaxed'
    finally:
        executor.shutdown()
        sim.destroy_node()


@pytest.mark.parametrize('parameters, reason', [
    ({'driver': 'table-2-2'}, 'unstable'),
    ({'driver': 'nobody'}, 'unknown driver'),
    ({'scenario': 'moon'}, 'unknown scenario'),
    ({'rate_hz': -1.0}, 'rate_hz'),
    ({'switch_time': 3.0, 'switch_driver': 'K_p=1'}, 'switch_driver'),
    ({'lockstep': True}, 'lockstep needs realtime_factor 0'),
])
def test_invalid_start_parameters_raise_with_the_reason(context, parameters, reason):
    with pytest.raises(SimulatorConfigError, match=reason):
        make_simulator(context, **parameters)


def test_main_runs_to_the_end_and_exits_non_zero_on_a_bad_driver(monkeypatch):
    with domains.domain_id() as domain_id:
        monkeypatch.setenv('ROS_DOMAIN_ID', str(domain_id))
        args = ['simulator', '--ros-args', '-p', 'realtime_factor:=0.0', '-p', 'duration:=0.5',
                '--log-level', 'warn']
        assert main(args) == 0
        assert main(['simulator', '--ros-args', '-p', 'driver:=table-2-2']) == 1


def test_lockstep_steps_on_each_answer_and_on_after_a_timeout(context):
    import steer_sim.simulator_node as simulator_node
    recorder = Recorder(context, diagnostics=True)
    answers = recorder.node.create_publisher(ScalarStamped, 'steering/assist_torque', SIGNAL_QOS)
    answered = {'on': True, 'count': 0}

    def answer(msg):                        # a controller: one assist per wheel-angle sample
        if answered['on']:
            reply = ScalarStamped()
            reply.header.stamp = msg.header.stamp
            reply.value = 0.0
            answers.publish(reply)
            answered['count'] += 1

    recorder.node.create_subscription(ScalarStamped, 'steering/wheel_angle', answer, SIGNAL_QOS)
    sim, executor = start(context, recorder, realtime_factor=0.0, lockstep=True,
                          wait_for_subscribers=1, duration=20.0)
    try:
        # answered at once: far more than the 100 samples/s of the 10 ms timer
        wall = time.monotonic()
        assert spin_until(executor, lambda: recorder.count() >= 300, 20.0)
        assert recorder.count() / (time.monotonic() - wall) > 150.0
        assert sim._lockstep_timeouts == 0
        # silent: one sample per LOCKSTEP_TIMEOUT, each counted
        answered['on'] = False
        spin_until(executor, lambda: False, 0.5)
        silent_from, timeouts_from = recorder.count(), sim._lockstep_timeouts
        spin_until(executor, lambda: False, 2.5 * simulator_node.LOCKSTEP_TIMEOUT)
        # the sample of a timeout at the end of that wait may still be on its way: let it come
        assert spin_until(executor, lambda: recorder.count() - silent_from
                          >= sim._lockstep_timeouts - timeouts_from, 0.5)
        stepped = recorder.count() - silent_from
        assert timeouts_from == 0
        assert 1 <= stepped <= 4 and sim._lockstep_timeouts == stepped
        recorder.diagnostics.clear()
        assert spin_until(executor, lambda: recorder.diagnostics, 3.0)
        values = {kv.key: kv.value for kv in recorder.diagnostics[-1].status[0].values}
        assert values['lockstep'] == 'True' and int(values['lockstep_timeouts']) >= stepped
    finally:
        executor.shutdown()
        sim.destroy_node()
    # lockstep or not, nothing is lost: consecutive stamps
    stamps = [stamp for stamp, _ in recorder.samples['wheel_angle']]
    assert set(np.diff(stamps)) == {10_000_000}


def test_lockstep_does_not_take_a_blocked_executor_for_a_silent_controller(context):
    # found by bench/soak.py: a fit holding the GIL (or a loaded machine) blocks the executor
    # for more than LOCKSTEP_TIMEOUT; in the first wait after it the controller's answer is
    # published, but the simulator's timer ran before the answer was taken and counted a
    # timeout (stepping the next sample without its assist)
    import steer_sim.simulator_node as simulator_node
    recorder = Recorder(context)
    answers = recorder.node.create_publisher(ScalarStamped, 'steering/assist_torque', SIGNAL_QOS)

    def answer(msg):
        reply = ScalarStamped()
        reply.header.stamp = msg.header.stamp
        answers.publish(reply)

    recorder.node.create_subscription(ScalarStamped, 'steering/wheel_angle', answer, SIGNAL_QOS)
    # the recorder (the controller) is added before the simulator: in a wait where both
    # are ready, its subscriptions run first, then the simulator's timer
    sim, executor = start(context, recorder, realtime_factor=0.0, lockstep=True,
                          wait_for_subscribers=1, duration=20.0)
    try:
        assert spin_until(executor, lambda: recorder.count() >= 100, 20.0)
        for _ in range(2):
            time.sleep(1.5 * simulator_node.LOCKSTEP_TIMEOUT)     # the executor is blocked
            reached = recorder.count() + 50
            assert spin_until(executor, lambda: recorder.count() >= reached, 20.0)
        assert sim.counters()['lockstep_timeouts'] == 0
    finally:
        executor.shutdown()
        sim.destroy_node()
    stamps = [stamp for stamp, _ in recorder.samples['wheel_angle']]
    assert set(np.diff(stamps)) == {10_000_000}
