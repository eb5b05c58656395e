# Tests of the ROS-free simulation core (steer_sim.simulation); no rclpy import.
import dataclasses

import numpy as np
import pytest
from steer_model.datasets import closed_loop_run
from steer_model.parameters import identifiable_combinations
from steer_model.profiles import get_driver
from steer_model.scenarios import make_scenario
from steer_sim.simulation import chunk_seed, ClosedLoopSimulation, SimulationConfig


def run(sim, count=None):
    """Step ``count`` samples (or until done); return an (N, 5) array t, rho, e, T, delta."""
    rows = []
    while not sim.done and (count is None or len(rows) < count):
        s = sim.step()
        rows.append((s.t, s.curvature, s.lateral_error, s.torque, s.wheel_angle))
    return np.array(rows)


def reference(table):
    return np.column_stack([table.t, table.curvature, table.lateral_error, table.torque,
                            table.wheel_angle])


@pytest.mark.parametrize('driver, scenario, duration', [
    ('tight', 'curvy-road', 50.0),
    ('smooth', 'mixed-road', 30.0),
    ('salvucci-gray', 'curvy-windy', 20.0),
])
def test_reproduces_closed_loop_run(driver, scenario, duration):
    config = SimulationConfig(driver=driver, scenario=scenario, duration=duration, seed=3,
                              remnant_std=0.3)
    got = run(ClosedLoopSimulation(config))
    want = reference(closed_loop_run(driver, scenario, duration, 0.01, 3, 0.3))
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)


def test_time_is_exact_and_run_ends():
    sim = ClosedLoopSimulation(SimulationConfig(scenario='curvy-road', duration=1.0, dt=0.02))
    data = run(sim)
    assert len(data) == 50 and sim.done and sim.total_samples == 50
    np.testing.assert_array_equal(data[:, 0], np.arange(50) * 0.02)
    with pytest.raises(RuntimeError, match='finished'):
        sim.step()


def test_forever_runs_past_one_period_with_new_chunks():
    # duration 0: curvy-road (50 s) continues with chunk 1 (derived seed)
    sim = ClosedLoopSimulation(SimulationConfig(scenario='curvy-road', remnant_std=0.2))
    assert sim.total_samples is None
    data = run(sim, 5200)
    assert not sim.done and np.all(np.isfinite(data))
    # the first period equals a single 50 s run with the seed itself
    want = reference(closed_loop_run('smooth', 'curvy-road', 50.0, 0.01, 0, 0.2))
    np.testing.assert_allclose(data[:5000], want, rtol=1e-9, atol=1e-12)
    # chunk 1: the same (deterministic) road, the remnant of the derived seed
    remnant = make_scenario('curvy-road').sample(50.0, 0.01, chunk_seed(0, 1), 1.0)
    np.testing.assert_allclose(data[5000:, 1], remnant.curvature[:200])
    assert chunk_seed(0, 0) == 0 and chunk_seed(0, 1) != chunk_seed(0, 2) != 0
    # the state carries over the chunk boundary: no jump in the lateral error
    assert abs(data[5000, 2] - data[4999, 2]) < 0.01


def test_switch_keeps_vehicle_state_and_changes_torque():
    base = SimulationConfig(driver='smooth', scenario='curvy-road', duration=30.0,
                            remnant_std=0.0)
    plain = run(ClosedLoopSimulation(base))
    sim = ClosedLoopSimulation(dataclasses.replace(base, switch_time=10.0,
                                                   switch_driver='stiff'))
    assert sim.switch_pending and sim.ground_truth().driver == 'smooth'
    before = run(sim, 1000)
    assert not sim.switched
    x_before = sim.state
    after = run(sim)
    assert sim.switched and sim.switched_at == pytest.approx(10.0)
    assert sim.ground_truth().driver == 'stiff' and sim.ground_truth().since == 10.0
    assert sim.truth_version == 1
    # identical up to the switch, then the torque behaves differently
    np.testing.assert_array_equal(before, plain[:1000])
    assert after[0, 3] == pytest.approx(x_before[sim.state_names.index('x_3')])
    difference = np.abs(after[100:, 3] - plain[1100:, 3]).max()
    assert difference > 0.1 * np.abs(plain[:, 3]).max()
    # the vehicle state was kept: the lateral error is continuous at the switch
    assert abs(after[0, 2] - before[-1, 2]) < 1e-3


def test_switch_to_a_different_structure_maps_the_state():
    sim = ClosedLoopSimulation(SimulationConfig(driver='tight', scenario='curvy-road',
                                                duration=20.0, switch_time=5.0,
                                                switch_driver='salvucci-gray',
                                                remnant_std=0.0))
    run(sim, 500)
    x_old = dict(zip(sim.state_names, sim.state))
    sample = sim.step()
    x_new = dict(zip(sim.state_names, sim.state))
    assert 'arm_torque' in x_new and 'x_3' not in x_new
    # the driver's torque carries over (x_3 -> arm_torque): no jump at the switch
    assert sample.torque == pytest.approx(x_old['x_3'])
    truth = sim.ground_truth()
    assert truth.model == 'salvucci-gray' and truth.values == () and truth.parameter_names == ()
    rest = run(sim)
    assert np.all(np.isfinite(rest)) and np.abs(rest[:, 2]).max() < 2.0
    assert abs(rest[0, 2] - sample.lateral_error) < 1e-3
    assert set(x_old) & set(x_new) >= {'V_y', 'r', 'psi_L', 'delta_sw', 'lateral_error'}


def test_assist_changes_wheel_angle_and_expires():
    config = SimulationConfig(scenario='curvy-road', duration=5.0, assist_timeout=0.2)
    plain = run(ClosedLoopSimulation(config))
    sim = ClosedLoopSimulation(config)
    run(sim, 100)
    assert not sim.assist_active() and sim.assist_torque == 0.0 and not sim.assist_expired
    sim.set_assist(1.5)
    assert sim.assist_active() and sim.assist_torque == 1.5
    applied = [sim.step().assist_torque for _ in range(25)]
    # held for assist_timeout / dt = 20 samples, then expired
    assert applied == [1.5] * 20 + [0.0] * 5
    assert sim.assist_expired and sim.assist_expirations == 1
    data = run(sim)
    # the positive (left) assist torque turned the wheel to the left, visibly,
    # and once it expired the driver brought the wheel back
    change = data[:, 4] - plain[125:, 4]
    assert change[:20].max() > 5e-3
    assert np.abs(change[-50:]).max() < 0.3 * np.abs(change).max()
    with pytest.raises(ValueError, match='finite'):
        sim.set_assist(float('nan'))


def test_assist_reset_before_expiry_extends_the_hold():
    sim = ClosedLoopSimulation(SimulationConfig(scenario='curvy-road', assist_timeout=0.05))
    sim.set_assist(-1.0)
    applied = []
    for k in range(12):
        if k == 3:
            sim.set_assist(2.0)
        applied.append(sim.step().assist_torque)
    assert applied == [-1.0] * 3 + [2.0] * 5 + [0.0] * 4
    assert sim.assist_expirations == 1


@pytest.mark.parametrize('changes, match', [
    ({'driver': 'nobody'}, 'unknown driver'),
    ({'driver': 'table-2-2'}, 'unstable'),
    ({'driver': 'table-3-3-set-1'}, 'unstable'),
    ({'driver': 'K_p=0.1'}, 'missing'),
    ({'driver': ''}, 'driver must be'),
    ({'scenario': 'moon'}, 'unknown scenario'),
    ({'speed': -1.0}, 'speed'),
    ({'speed': 45.0}, 'unstable'),
    ({'dt': 0.0}, 'dt must be'),
    ({'dt': float('nan')}, 'dt must be finite'),
    ({'duration': -1.0}, 'duration'),
    ({'remnant_std': -0.1}, 'remnant_std'),
    ({'seed': -1}, 'seed'),
    ({'assist_timeout': 0.0}, 'assist_timeout'),
    ({'switch_time': 5.0, 'switch_driver': 'table-2-2'}, 'switch_driver .* unstable'),
])
def test_invalid_configuration_is_rejected_with_the_reason(changes, match):
    with pytest.raises(ValueError, match=match):
        ClosedLoopSimulation(dataclasses.replace(SimulationConfig(), **changes))


def test_reconfigure_is_atomic():
    sim = ClosedLoopSimulation(SimulationConfig(scenario='curvy-road', switch_time=20.0,
                                                switch_driver='tight'))
    run(sim, 300)
    config, x, version = sim.config, sim.state, sim.truth_version
    # a valid driver together with an unstable speed: nothing changes
    with pytest.raises(ValueError, match='unstable'):
        sim.reconfigure(driver='relaxed', speed=45.0)
    with pytest.raises(ValueError, match='cannot change seed'):
        sim.reconfigure(seed=4)
    with pytest.raises(ValueError, match='not after the current simulated time'):
        sim.reconfigure(switch_time=1.0)
    with pytest.raises(ValueError, match='unstable'):
        sim.reconfigure(switch_driver='table-2-2')
    assert sim.config == config and sim.truth_version == version
    np.testing.assert_array_equal(sim.state, x)
    assert sim.driver_text == 'smooth' and sim.switch_pending

    sim.reconfigure(driver='relaxed', speed=20.0)
    truth = sim.ground_truth()
    assert truth.driver == 'relaxed' and truth.speed == 20.0 and truth.since == 3.0
    assert sim.truth_version == version + 1
    np.testing.assert_array_equal(sim.state, x)     # the state is kept
    want = identifiable_combinations(get_driver('relaxed').values, 20.0)
    assert dict(zip(truth.combination_names, truth.combination_values)) == want
    # speed alone rebuilds the current driver; the pending switch is rebuilt too
    sim.reconfigure(speed=22.0)
    assert sim.ground_truth().speed == 22.0 and sim.truth_version == version + 2
    sim.reconfigure(switch_driver='')
    assert not sim.switch_pending
    sim.reconfigure(switch_time=4.0, switch_driver='stiff')
    run(sim, 101)
    assert sim.switched and sim.driver_text == 'stiff'
    sim.reconfigure(scenario='windy-straight', remnant_std=0.0)
    s = sim.step()
    assert s.curvature == 0.0 and sim.config.scenario == 'windy-straight'


def test_ground_truth_of_simplified_driver_uses_the_reference_block():
    sim = ClosedLoopSimulation(SimulationConfig(
        driver='K_p=0.1,K_c=1.7,T_I=0.37,T_L=1.15,tau_p=0.07'))
    truth = sim.ground_truth()
    assert truth.model == 'simplified'
    assert truth.parameter_names == ('K_p', 'K_c', 'T_I', 'T_L', 'tau_p')
    assert truth.values == (0.1, 1.7, 0.37, 1.15, 0.07)
    # combinations of the equivalent full driver (K_r = 2.46, K_t = 6.15)
    G = 2.46 * 25.0 + 6.15
    assert truth.combination_names == ('G*K_p', 'G*K_c', 'K_t')
    np.testing.assert_allclose(truth.combination_values, (G * 0.1, G * 1.7, 6.15))


def test_explicit_full_values_are_accepted():
    text = 'K_p=0.6,K_c=8.0,T_I=0.37,T_L=1.15,tau_p=0.01,K_r=1.7,K_t=8.6'
    truth = ClosedLoopSimulation(SimulationConfig(driver=text)).ground_truth()
    assert truth.model == 'full' and truth.values == (0.6, 8.0, 0.37, 1.15, 0.01, 1.7, 8.6)
    assert truth.driver == text


def _drive(config, assist=None):
    """Step a simulation to its end; with ``assist`` [N m] per sample set before each step."""
    sim = ClosedLoopSimulation(config)
    rows = []
    while not sim.done:
        if assist is not None:
            sim.set_assist(float(assist[sim.index]))
        s = sim.step()
        rows.append((s.t, s.lateral_error, s.torque, s.wheel_angle))
    return np.array(rows)


def test_hands_off_the_human_no_longer_steers():
    hands_on = SimulationConfig(driver='smooth', scenario='curvy-road', duration=20.0,
                                remnant_std=0.2, seed=4)
    human = _drive(hands_on)
    off = _drive(dataclasses.replace(hands_on, hands_off=True))
    assert np.all(off[:, 2] == 0.0)                      # the torque sensor reads zero
    # neither the driver nor the remnant acts: the same drive at any remnant
    np.testing.assert_array_equal(
        off, _drive(dataclasses.replace(hands_on, hands_off=True, remnant_std=0.0)))
    # nobody steers: the car leaves the lane in the bends, the human's stays in it
    assert np.max(np.abs(human[:, 1])) < 0.5 < 2.0 < np.max(np.abs(off[:, 1]))


def test_hands_off_with_the_humans_torque_as_assist_is_the_human_drive():
    # the column does not care who applies the torque: the human's own torque, applied
    # as an assist, steers the car as the human did.  The assist is held over each
    # sample (zero-order hold): the mean of the torque over the sample stands in for it
    hands_on = SimulationConfig(driver='tight', scenario='curvy-road', duration=20.0,
                                remnant_std=0.0, seed=2)
    human = _drive(hands_on)
    torque = human[:, 2]
    held = np.append(0.5 * (torque[:-1] + torque[1:]), torque[-1])
    replayed = _drive(dataclasses.replace(hands_on, hands_off=True, assist_timeout=0.02),
                      assist=held)
    for column in (1, 3):                                # lateral error, wheel angle
        residual = np.var(human[:, column] - replayed[:, column]) / np.var(human[:, column])
        assert residual < 1e-3, (column, residual)


def test_letting_go_at_run_time_keeps_the_state():
    config = SimulationConfig(driver='smooth', scenario='curvy-road', duration=6.0,
                              remnant_std=0.0, seed=1)
    sim = ClosedLoopSimulation(config)
    before = [sim.step() for _ in range(300)]
    sim.reconfigure(hands_off=True)
    after = [sim.step() for _ in range(3)]
    assert sim.config.hands_off and after[0].torque == 0.0 and before[-1].torque != 0.0
    # the wheel angle is a state: it moves on smoothly, no jump at the release
    steps = np.abs(np.diff([s.wheel_angle for s in before[-50:]]))
    assert abs(after[0].wheel_angle - before[-1].wheel_angle) < 3 * steps.max()
    sim.reconfigure(hands_off=False)
    assert sim.step().torque != 0.0
    with pytest.raises(ValueError, match='hands_off must be true or false'):
        sim.reconfigure(hands_off='yes')
