"""The controller in the simulator's loop, without ROS: it drives like its driver, safely.

Cross-package (the controller package itself never imports the simulator):
the core of ``steer_sim`` runs the vehicle and, hands on, the human driver;
the controller's assist torque is applied from the next sample on.
"""

import numpy as np
import pytest
from steer_controller import ControllerSettings, HumanLikeController, check_assist, \
    profile_from_text, shared_authority_limit
from steer_estimator.metrics import vaf
from steer_sim.simulation import ClosedLoopSimulation, SimulationConfig

#: The tests over topics are timing-sensitive (a closed loop of nodes in lockstep, whose
#: timeouts are counted): ``make test`` runs the tests marked ``serial`` alone, after the others
#: (pytest.ini).  The core loops (no ROS) run with the others.
serial = pytest.mark.serial

DRIVER = 'smooth'


def drive(hands_off, controller=None, duration=40.0, seed=3, remnant=0.0, driver=DRIVER):
    """Run the simulator core (hands on or off) with an optional controller in the loop."""
    sim = ClosedLoopSimulation(SimulationConfig(driver=driver, scenario='mixed-road', seed=seed,
                                                remnant_std=remnant, duration=duration,
                                                hands_off=hands_off))
    rows = []
    while not sim.done:
        sample = sim.step()
        if controller is not None:
            out = controller.step(sample.t, sample.curvature, sample.lateral_error,
                                  sample.wheel_angle)
            sim.set_assist(out.assist_torque)
        rows.append((sample.t, sample.lateral_error, sample.torque, sample.wheel_angle,
                     sample.assist_torque))
    return np.array(rows)


def test_automated_mode_with_the_drivers_profile_drives_like_the_driver():
    human = drive(hands_off=False)
    controller = HumanLikeController(ControllerSettings(mode='automated'),
                                     profile_from_text(DRIVER))
    automated = drive(hands_off=True, controller=controller)
    assert np.all(automated[:, 2] == 0.0)                 # hands off: no human torque
    assert vaf(human[:, 3], automated[:, 3]) > 99.0        # wheel angle
    assert vaf(human[:, 1], automated[:, 1]) > 99.0        # lateral error
    assert np.max(np.abs(automated[:, 1])) < 0.5           # in lane
    assert controller.counters['limited'] == 0


def test_shared_mode_takes_about_authority_of_the_humans_torque():
    human = drive(hands_off=False, remnant=0.0)
    for authority in (0.3, 0.6):
        controller = HumanLikeController(ControllerSettings(mode='shared', authority=authority),
                                         profile_from_text(DRIVER))
        shared = drive(hands_off=False, controller=controller)
        # assist = authority x the controller's torque, and the controller's torque is the
        # human's (the same driver, the same states): human + assist = (1 + authority) x
        # human carries the drive, so the human's torque shrinks to 1 / (1 + authority) of
        # what it is alone -- by about the authority when it is small
        ratio = np.sqrt(np.mean(shared[500:, 2] ** 2) / np.mean(human[500:, 2] ** 2))
        assert ratio == pytest.approx(1.0 / (1.0 + authority), abs=0.03), (authority, ratio)
        # the human reacts to the help, so the drive is close to, not the same as, alone
        assert vaf(human[:, 3], shared[:, 3]) > 95.0


def test_the_shared_loops_the_check_refuses_do_oscillate():
    # the human drives like `stiff` (remnant 0.2 N m) and the controller carries stiff's own
    # profile: where the check says no, the real loop (simulator: vehicle, column, human, the
    # assist a sample late) amplifies the remnant or oscillates at the torque limit
    profile = profile_from_text('stiff')
    settings = ControllerSettings(mode='shared')
    limit = shared_authority_limit(profile, min_damping=settings.min_damping)
    unstable_from = shared_authority_limit(profile)               # damping not required
    assert 0.2 <= limit < unstable_from < 0.9
    alone = drive(hands_off=False, driver='stiff', duration=60.0, remnant=0.2)
    late = slice(2000, None)

    def steering_torque(run):                                     # the human's plus the assist
        return np.sqrt(np.mean((run[late, 2] + run[late, 4]) ** 2))

    results = {}
    for authority in (limit, limit + 0.15, unstable_from + 0.2):
        shared = settings.replace(authority=authority)
        if authority > limit:
            assert 'acceptable up to authority' in \
                HumanLikeController(shared).set_profile(profile)
            # what the check prevents, forced past it (the settings replaced directly)
            controller = HumanLikeController(shared.replace(authority=0.0), profile)
            controller.settings = shared
        else:
            controller = HumanLikeController(shared, profile)
        run = drive(hands_off=False, controller=controller, driver='stiff', duration=60.0,
                    remnant=0.2)
        results[authority] = (steering_torque(run) / steering_torque(alone),
                              controller.counters['limited'] / len(run))
    (safe, safe_limited), (damped, _), (unstable, unstable_limited) = results.values()
    assert safe < 1.8 and safe_limited == 0.0
    assert damped > 2.5 * safe                     # lightly damped: the remnant amplified
    assert unstable_limited > 0.3                  # unstable: held only by the torque limit
    assert unstable > damped


def test_an_assist_that_does_not_suit_the_driver_now_is_faded_and_had_to_be():
    # the human drives like `stiff` (remnant 0.2 N m) while the assist still runs smooth's
    # profile (accepted earlier); the estimator's stiff-like profile is refused (stiff's own
    # shared loop), but it says who is driving: that pair is lightly damped above 0.5
    smooth, stiff = profile_from_text('smooth'), profile_from_text('stiff')
    authority = 0.7
    settings = ControllerSettings(mode='shared', authority=authority)
    assert check_assist(stiff, smooth, authority=0.5, min_damping=settings.min_damping) is None
    assert 'lightly damped' in check_assist(stiff, smooth, authority=authority,
                                            min_damping=settings.min_damping)
    alone = drive(hands_off=False, driver='stiff', duration=60.0, remnant=0.2)
    late = slice(2000, None)

    def steering_torque(run):                                     # the human's plus the assist
        return np.sqrt(np.mean((run[late, 2] + run[late, 4]) ** 2))

    ratios = {}
    for share in (0.5, authority):            # without the estimate: smooth's assist goes on
        controller = HumanLikeController(settings.replace(authority=share), smooth)
        run = drive(hands_off=False, controller=controller, driver='stiff', duration=60.0,
                    remnant=0.2)
        ratios[share] = steering_torque(run) / steering_torque(alone)
    assert ratios[0.5] < 1.9
    assert ratios[authority] > 2.0 * ratios[0.5]                  # the remnant amplified

    class Told(HumanLikeController):
        """The controller, told the estimator's stiff-like profile at 10 s."""

        def step(self, t, *signals):
            if t >= 10.0 and self.counters['profiles_refused'] == 0:
                assert 'lightly damped' in self.set_profile(stiff)
            return super().step(t, *signals)

    controller = Told(settings, smooth)
    run = drive(hands_off=False, controller=controller, driver='stiff', duration=60.0,
                remnant=0.2)
    assert controller.mismatch and controller.counters['mismatch_fades'] == 1
    assert np.all(run[late, 4] == 0.0)                            # faded: the human alone
    assert steering_torque(run) / steering_torque(alone) == pytest.approx(1.0, abs=0.1)


def test_torque_and_rate_limits_hold():
    settings = ControllerSettings(mode='automated', max_torque=0.3, max_torque_rate=2.0,
                                  fade_s=0.0)
    controller = HumanLikeController(settings, profile_from_text(DRIVER))
    out = drive(hands_off=True, controller=controller, duration=20.0)
    assist = out[:, 4]
    assert np.max(np.abs(assist)) <= 0.3 + 1e-12
    assert np.max(np.abs(np.diff(assist))) <= 2.0 * 0.01 + 1e-12
    assert controller.counters['limited'] > 0


# ---------------------------------------------------------------------------- over topics
@pytest.fixture
def context():
    """Yield a private, initialised rclpy context on a free domain id."""
    import os

    from steer_common import domains
    import rclpy
    from rclpy.context import Context
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    with domains.domain_id() as domain_id:
        ctx = Context()
        rclpy.init(context=ctx, domain_id=domain_id)
        try:
            yield ctx
        finally:
            ctx.try_shutdown()


def topic_loop(ctx, sim_parameters, controller_parameters, timeout=120.0):
    """Run the simulator node (lockstep) and the controller node; return the signals."""
    import time

    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from steer_common.qos import SIGNAL_QOS
    from steer_controller.controller_node import ControllerNode
    from steer_msgs.msg import ScalarStamped
    from steer_sim.simulator_node import SIGNAL_TOPICS, SimulatorNode

    controller = ControllerNode(context=ctx, parameter_overrides=[
        Parameter(k, value=v) for k, v in controller_parameters.items()])
    from steer_sim.simulator_node import NOISE_PARAMETERS
    # the loop's mechanics against the core's noise-free loop: no sensor noise, the wind
    # at the centre of gravity (the node's defaults are a real car's sensors)
    exact = dict({name: 0.0 for name in NOISE_PARAMETERS}, wind_lever_arm=0.0,
                 publish_sensors=False)
    simulator = SimulatorNode(context=ctx, parameter_overrides=[
        Parameter(k, value=v) for k, v in dict(
            {'realtime_factor': 0.0, 'lockstep': True, 'wait_for_subscribers': 1},
            **exact, **sim_parameters).items()])
    recorder = Node('recorder', context=ctx)
    records = {name: {} for name in SIGNAL_TOPICS}
    for name, topic in SIGNAL_TOPICS.items():
        recorder.create_subscription(
            ScalarStamped, topic, lambda m, name=name: records[name].__setitem__(
                m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec, m.value), SIGNAL_QOS)
    executor = SingleThreadedExecutor(context=ctx)
    for node in (controller, simulator, recorder):
        executor.add_node(node)
    try:
        end = time.monotonic() + timeout
        while not simulator.finished.is_set() and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        for _ in range(20):
            executor.spin_once(timeout_sec=0.01)
        assert simulator.finished.is_set(), (
            f'the loop timed out: started {simulator._started}, sample '
            f'{simulator.simulation.index}, awaiting {simulator._awaiting_ns}, subscribers '
            f'{ {f: p.get_subscription_count() for f, p in simulator._signal_pubs.items()} }, '
            f'controller {controller.counters()}')
        timeouts = simulator._lockstep_timeouts
        counters = controller.counters()
    finally:
        executor.shutdown(timeout_sec=1.0)
        for node in (recorder, simulator, controller):
            node.destroy_node()
    stamps = sorted(records['wheel_angle'])
    return {name: np.array([records[name][k] for k in stamps]) for name in records}, \
        timeouts, counters


@serial
def test_over_topics_in_lockstep_the_loop_is_the_cores_loop(context):
    # automated, hands off from the start, the true profile: the ROS loop (simulator and
    # controller nodes, lockstep) is sample for sample the core loop of the first test
    duration = 20.0
    signals, timeouts, counters = topic_loop(
        context, {'driver': DRIVER, 'scenario': 'mixed-road', 'seed': 3, 'remnant_std': 0.0,
                  'duration': duration, 'hands_off': True},
        {'mode': 'automated', 'profile': DRIVER})
    controller = HumanLikeController(ControllerSettings(mode='automated'),
                                     profile_from_text(DRIVER))
    core = drive(hands_off=True, controller=controller, duration=duration)
    assert timeouts == 0 and counters['late'] == 0 and counters['dropped_pending'] == 0
    assert signals['wheel_angle'].size == core.shape[0] == int(duration * 100)
    np.testing.assert_allclose(signals['wheel_angle'], core[:, 3], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(signals['lateral_error'], core[:, 1], rtol=1e-9, atol=1e-12)
    assert np.all(signals['torque'] == 0.0)
    assert np.max(np.abs(signals['lateral_error'])) < 0.5          # in lane


@serial
def test_over_topics_shared_mode_takes_about_authority_of_the_humans_torque(context):
    duration = 20.0
    sim = {'driver': DRIVER, 'scenario': 'mixed-road', 'seed': 3, 'remnant_std': 0.0,
           'duration': duration}
    signals, timeouts, _ = topic_loop(context, sim, {'mode': 'shared', 'authority': 0.5,
                                                     'profile': DRIVER})
    human = drive(hands_off=False, duration=duration)
    ratio = np.sqrt(np.mean(signals['torque'][500:] ** 2) / np.mean(human[500:, 2] ** 2))
    assert timeouts == 0
    assert ratio == pytest.approx(1.0 / 1.5, abs=0.03)


@serial
def test_the_control_demo_learns_shares_and_then_steers(context):
    # steer-demo --control, short: 20 s windows, remnant 10 % of the torque variance; the
    # controller takes the accumulated profiles (accumulate, the estimator's default and
    # steer-demo's), one every hop once a window is pooled
    from steer_bringup.demo import control_summary, run_control_loop
    result = run_control_loop(duration=70.0, remnant=0.1, seed=2, shared_s=15.0,
                              estimator_parameters={'window_s': 20.0, 'hop_s': 5.0,
                                                    'accumulate': True},
                              context=context, timeout=300.0)
    assert not result.timed_out
    assert result.shared_from is not None and result.automated_from is not None
    assert 20.0 <= result.shared_from < result.automated_from <= 70.0
    assert result.signals['t'].size == 7000
    human = result.phase('human')
    # before the controller takes over, the loop is the human alone, sample for sample
    np.testing.assert_allclose(result.signals['wheel_angle'][human],
                               result.alone['wheel_angle'][human], rtol=1e-9, atol=1e-12)
    assert np.all(result.signals['assist_torque'][human] == 0.0)
    automated = result.phase('automated')
    # hands off: the torque sensor reads its own noise only (0.02 N m, a real sensor's)
    assert np.std(result.signals['torque'][automated]) < 0.03
    assert np.max(np.abs(result.signals['lateral_error'][automated])) < 0.5
    shared = result.phase('shared')
    help_share = 1 - np.sqrt(np.mean(result.signals['torque'][shared] ** 2) /
                             np.mean(result.alone['torque'][shared] ** 2))
    assert 0.05 < help_share < 0.5
    assert result.controller_counters['profiles_refused'] == 0
    assert result.profiles and all(p['profile_kind'] == 'accumulated' for p in result.profiles)
    lines = control_summary(result, 0.5)
    assert len(lines) == 3 and 'the help took' in lines[1]
