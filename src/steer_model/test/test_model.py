"""Physics identities and behaviour of the steer_model package."""

import dataclasses

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

from steer_model import (VehicleParameters, build_system, discretize, get_driver, lsim,
                         max_real_eigenvalue, simulate, simulator_profile_names,
                         sum_squared_error, thesis_tables)
from steer_model.stability import (assisted_loop_eigenvalues, shared_loop_eigenvalues,
                                   shared_loop_max_real_eigenvalue)
from steer_model._kernelgen import module_source
from steer_model.datasets import closed_loop_run, thesis_step1_data
from steer_model.scenarios import make_scenario, scenario_names
from steer_model.statespace import (StateSpace, steering_column_matrices,
                                    vehicle_lateral_matrices)

TABLE_2_2 = dict(K_p=0.11, K_c=7.78, T_I=2.96, T_L=1.53, tau_p=0.001, K_r=2.46, K_t=6.15)
VEHICLE = VehicleParameters()


def test_table_2_1_is_the_default_vehicle():
    assert thesis_tables()['table_2_1_vehicle'] == {
        k: v for k, v in VEHICLE.as_dict().items() if k not in ('T_N', 'name')}
    assert VEHICLE.label == 'thesis-sedan' and VEHICLE.replace(m=1500.0).label == 'custom'
    assert VEHICLE.T_N == 0.1


def test_neutral_steer_steady_state_yaw_rate():
    # l_f C_f = l_r C_r: neutral steer, r = V_x delta / (l_f + l_r), delta = delta_sw / S_r.
    A, B = vehicle_lateral_matrices(VEHICLE)
    delta_sw = 0.1
    V_y, r = -np.linalg.solve(A, B[:, 0] * delta_sw)
    expected = VEHICLE.V_x * (delta_sw / VEHICLE.S_r) / VEHICLE.wheelbase
    assert r == pytest.approx(expected, rel=1e-12)
    # ... and it stays neutral at other speeds.
    fast = VEHICLE.replace(V_x=35.0)
    A, B = vehicle_lateral_matrices(fast)
    assert -np.linalg.solve(A, B[:, 0])[1] == pytest.approx(35.0 / 15.0 / 2.8, rel=1e-12)


def test_steering_column_static_gain_is_one_over_stiffness():
    A, B = steering_column_matrices(VEHICLE)
    angle, rate = -np.linalg.solve(A, B[:, 0] * 2.0)
    assert angle == pytest.approx(2.0 / VEHICLE.K_w)
    assert rate == pytest.approx(0.0, abs=1e-15)


def test_pade_matches_a_true_delay_at_low_frequency():
    # x_2 -> (1 - tau s / 2) x_2 is the first-order Pade of exp(-tau s), Eq. 2-18.
    tau = 0.1
    for omega in (0.1, 1.0, 3.0):
        s = 1j * omega
        pade = (1 - tau * s / 2) / (1 + tau * s / 2)
        error = abs(pade - np.exp(-tau * s))
        assert abs(pade) == pytest.approx(1.0)           # all-pass
        assert error <= (omega * tau) ** 3 / 12 * 1.01   # third-order accurate
    assert abs((1 - 0.5j) / (1 + 0.5j) - np.exp(-1j)) > 1e-3  # and not exact


def test_pade_delay_in_the_driver_shifts_the_torque():
    # The delay of the visual command shows in the torque response: a larger
    # tau_p delays the torque peak of a curvature step.
    dt = 0.001
    t = np.arange(0, 1.0, dt)
    inputs = np.column_stack([np.where(t > 0.1, 1e-3, 0.0), np.zeros_like(t)])
    short = dict(TABLE_2_2, tau_p=0.001)
    long = dict(TABLE_2_2, tau_p=0.1)
    y = simulate(np.array([list(short.values()), list(long.values())]), inputs, dt)
    crossing = [np.argmax(np.abs(y[i, :, 0]) > 0.5 * np.abs(y[i, :, 0]).max()) for i in (0, 1)]
    assert (crossing[1] - crossing[0]) * dt == pytest.approx(0.1, abs=0.03)


def test_thesis_parameter_set_stability_as_measured_in_the_notes():
    ident = max_real_eigenvalue(TABLE_2_2, structure='ident')
    closed = max_real_eigenvalue(TABLE_2_2, structure='closed')
    assert ident == pytest.approx(-0.92, abs=0.01)
    assert closed == pytest.approx(+0.36, abs=0.01)


@pytest.mark.parametrize('name', simulator_profile_names())
def test_every_simulator_profile_is_closed_loop_stable(name):
    spec = get_driver(name)
    assert spec.closed_loop_stable
    assert max_real_eigenvalue(spec.values, model=spec.model, structure='closed') < -0.2
    run = closed_loop_run(name, 'curvy-road', seed=1, remnant_std=0.2)
    assert np.all(np.isfinite(run.lateral_error))
    assert np.abs(run.lateral_error).max() < 1.0


@pytest.mark.parametrize('name', ['smooth', 'stiff', 'tight'])
def test_the_shared_loop_is_the_driver_with_its_torque_scaled(name):
    # the column feels (1 + a) T_dr: the same loop as a driver whose K_r and K_t are both
    # (1 + a) times larger (G = K_r V_x + K_t scales with them, Eq. A-10), x_3 scaled
    spec = get_driver(name)
    assert spec.model == 'full'
    values = spec.values
    authorities = np.array([0.0, 0.3, 0.7, 1.0])
    shared = shared_loop_max_real_eigenvalue(spec.values, authority=authorities)
    for authority, pole in zip(authorities, shared):
        scaled = dict(values, K_r=values['K_r'] * (1 + authority),
                      K_t=values['K_t'] * (1 + authority))
        full = build_system(scaled, structure='closed')
        assert pole == pytest.approx(np.linalg.eigvals(full.A).real.max(), abs=1e-9)
    assert shared[0] == pytest.approx(max_real_eigenvalue(spec.values, structure='closed'))
    # batched over drivers and authorities at once
    batch = np.tile(list(values.values()), (4, 1))
    both = shared_loop_max_real_eigenvalue(batch, authority=authorities)
    np.testing.assert_allclose(both, shared)
    with pytest.raises(ValueError, match='authority'):
        shared_loop_max_real_eigenvalue(spec.values, authority=np.nan)


def test_the_assisted_loop_of_two_drivers_reduces_to_the_shared_and_the_plain_loops():
    human, assist = get_driver('stiff').values, get_driver('smooth').values
    names = list(human)

    def driver_alone_poles(values):
        return np.linalg.eigvals(build_system(values, structure='driver_only').A)

    def same(a, b):
        np.testing.assert_allclose(np.sort_complex(a), np.sort_complex(b), atol=1e-9)

    # a driver assisted by its own profile: the shared loop, and the difference of the two
    # copies of the driver's states, which follows the driver's own (stable) dynamics
    for authority in (0.0, 0.4, 0.9):
        same(assisted_loop_eigenvalues(human, human, authority=authority),
             np.concatenate([shared_loop_eigenvalues(human, authority=authority),
                             driver_alone_poles(human)]))
    # no authority: the human's loop, and the assist's states driven but not driving
    same(assisted_loop_eigenvalues(human, assist, authority=0.0),
         np.concatenate([np.linalg.eigvals(build_system(human, structure='closed').A),
                         driver_alone_poles(assist)]))
    # a simplified assist profile is the full one with the reference K_r, K_t
    from steer_model.statespace import SIMPLIFIED_NMS_REFERENCE
    simplified = [assist[n] for n in ('K_p', 'K_c', 'T_I', 'T_L', 'tau_p')]
    same(assisted_loop_eigenvalues(human, simplified, assist_model='simplified', authority=0.5),
         assisted_loop_eigenvalues(human, dict(assist, **SIMPLIFIED_NMS_REFERENCE),
                                   authority=0.5))
    # another driver's assist changes the loop, and batches broadcast
    mixed = assisted_loop_eigenvalues(human, assist, authority=0.5)
    assert np.max(np.abs(np.sort_complex(mixed) - np.sort_complex(
        assisted_loop_eigenvalues(human, human, authority=0.5)))) > 1e-3
    batch = assisted_loop_eigenvalues(np.tile([human[n] for n in names], (3, 1)),
                                      [assist[n] for n in names],
                                      authority=np.array([0.0, 0.5, 1.0]))
    assert batch.shape == (3, 12)
    same(batch[1], mixed)
    with pytest.raises(ValueError, match='authority'):
        assisted_loop_eigenvalues(human, assist, authority=np.inf)


def test_different_driver_keeps_the_lane():
    run = closed_loop_run('salvucci-gray', 'curvy-road', seed=1, remnant_std=0.2)
    assert np.abs(run.lateral_error).max() < 1.0
    assert np.std(run.torque) > 0.1


def test_zoh_matches_scipy_expm_and_converges_with_a_fine_integrator():
    system = build_system(TABLE_2_2)
    dt = 0.01
    n, m = system.B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = system.A * dt, system.B * dt
    E = scipy.linalg.expm(M)
    d = discretize(system, dt)
    np.testing.assert_allclose(d.A, E[:n, :n], atol=1e-12)
    np.testing.assert_allclose(d.B, E[:n, n:], atol=1e-12)
    # A smooth input, integrated with a fine-step RK solver, converges to the
    # ZOH result as the input's hold interval shrinks.
    duration = 4.0

    def u_of(t):
        return np.array([2e-3 * np.sin(1.3 * t), 0.2 * np.sin(0.7 * t)])
    errors = []
    for step in (0.02, 0.01, 0.005):
        t = np.arange(0, duration, step)
        y = lsim(discretize(system, step), np.array([u_of(tk) for tk in t]))
        sol = scipy.integrate.solve_ivp(lambda tt, x: system.A @ x + system.B @ u_of(tt),
                                        (0, t[-1]), np.zeros(n), t_eval=t, rtol=1e-10,
                                        atol=1e-12, method='LSODA')
        exact = (system.C @ sol.y).T
        errors.append(np.abs(y - exact).max() / np.abs(exact).max())
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 0.01
    # With an input that really is piecewise constant, ZOH is exact.
    t = np.arange(0, 2.0, dt)
    steps = np.column_stack([np.where(t >= 0.5, 1e-3, 0.0), np.where(t >= 1.0, 0.1, 0.0)])
    y = lsim(discretize(system, dt), steps)
    x = np.zeros(n)
    exact = []
    for k in range(t.size):
        exact.append(system.C @ x)
        sol = scipy.integrate.solve_ivp(lambda tt, xx: system.A @ xx + system.B @ steps[k],
                                        (0, dt), x, rtol=1e-11, atol=1e-13, method='LSODA')
        x = sol.y[:, -1]
    np.testing.assert_allclose(y, np.array(exact), atol=1e-9 * np.abs(y).max())


def test_batch_simulation_equals_one_at_a_time():
    rng = np.random.default_rng(3)
    params = np.array(list(TABLE_2_2.values())) * rng.uniform(0.7, 1.3, (7, 7))
    data = thesis_step1_data(duration=10.0)
    inputs = data.inputs()
    batch = simulate(params, inputs, 0.01)
    for i in range(params.shape[0]):
        np.testing.assert_array_equal(batch[i], simulate(params[i], inputs, 0.01))
    # The scoring kernel agrees with simulating and summing.
    target = batch[0]
    sse = sum_squared_error(discretize(build_system(params), 0.01), inputs, target)
    np.testing.assert_allclose(sse, ((batch - target) ** 2).sum(axis=1), rtol=1e-10)


def test_closed_loop_batch_and_generic_kernel_agree():
    import importlib
    simulate_module = importlib.import_module('steer_model.simulate')
    rng = np.random.default_rng(4)
    spec = get_driver('smooth')
    params = spec.vector() * rng.uniform(0.9, 1.1, (3, 7))
    signals = make_scenario('curvy-windy').sample(5.0, seed=2, remnant_std=0.2)
    system = discretize(build_system(params, structure='closed'), 0.01)
    fast = lsim(system, signals.closed_loop_inputs())
    kernels = simulate_module.KERNELS
    saved = kernels.pop((9, 4, 3))
    try:
        generic = lsim(system, signals.closed_loop_inputs())
    finally:
        kernels[(9, 4, 3)] = saved
    np.testing.assert_allclose(fast, generic, rtol=1e-12, atol=1e-15)


def test_simplified_wheel_angle_matches_the_full_model_at_set_1():
    data = thesis_step1_data(duration=50.0)
    set_1 = thesis_tables()['table_3_3_simplified_sets']['set-1']
    simplified = simulate(set_1, data.inputs(), 0.01, model='simplified')
    full = simulate(TABLE_2_2, data.inputs(), 0.01, model='full')
    residual = np.sum((full[:, 1] - simplified[:, 1]) ** 2)
    vaf = max(0.0, 1 - residual / np.sum(full[:, 1] ** 2)) * 100
    assert vaf >= 99.0
    # and the simplified model really has only five parameters
    with pytest.raises(ValueError, match='5 parameters'):
        simulate(list(TABLE_2_2.values()), data.inputs(), 0.01, model='simplified')


def test_fourth_set_carries_the_corrected_k_c():
    sets = thesis_tables()['table_3_3_simplified_sets']
    assert sets['set-4']['K_c'] == pytest.approx(1.5 * sets['set-1']['K_c'], abs=0.01)


@pytest.mark.parametrize('bad, reason', [
    (dict(TABLE_2_2, T_I=0.0), 'T_I'),
    (dict(TABLE_2_2, tau_p=-0.01), 'tau_p'),
    (dict(TABLE_2_2, T_L=float('nan')), 'T_L'),
    (dict(TABLE_2_2, K_c=-1.0), 'K_c'),
])
def test_invalid_parameter_sets_are_rejected_with_the_reason(bad, reason):
    with pytest.raises(ValueError, match=reason):
        build_system(bad)


def test_unstable_closed_loop_driver_is_rejected():
    with pytest.raises(ValueError, match='unstable closed-loop'):
        closed_loop_run('table-2-2')


def test_invalid_vehicle_is_rejected():
    with pytest.raises(ValueError, match='V_x'):
        VehicleParameters(V_x=0.0)


@pytest.mark.parametrize('name', scenario_names())
def test_scenarios_are_seeded_and_smooth(name):
    scenario = make_scenario(name)
    a = scenario.sample(30.0, seed=5, remnant_std=0.3)
    b = scenario.sample(30.0, seed=5, remnant_std=0.3)
    c = scenario.sample(30.0, seed=6, remnant_std=0.3)
    np.testing.assert_array_equal(a.remnant_torque, b.remnant_torque)
    np.testing.assert_array_equal(a.curvature, b.curvature)
    assert not np.array_equal(a.remnant_torque, c.remnant_torque)
    assert a.remnant_torque.std() == pytest.approx(0.3, rel=1e-6)
    # smooth bend entries: the curvature changes by small steps
    assert np.abs(np.diff(a.curvature)).max() < 5e-5
    if scenario.varying_speed:      # a driver's speed profile: smooth, seeded, in range
        np.testing.assert_array_equal(a.speed, b.speed)
        assert 10.0 <= a.speed.min() and a.speed.max() <= 30.0
        assert np.abs(np.diff(a.speed)).max() <= 2.0 * 0.01
    else:
        assert np.all(a.speed == scenario.speed)


def test_curvy_road_is_thesis_like():
    signals = make_scenario('curvy-road').sample()
    assert signals.t[-1] == pytest.approx(49.99)
    assert np.sum(signals.curvature > 1e-3) > 0 and np.sum(signals.curvature < -1e-3) > 0
    assert make_scenario('mixed-road').default_duration > 60.0


def test_kernels_are_current():
    from importlib import resources
    committed = resources.files('steer_model').joinpath('_kernels.py').read_text()
    assert committed == module_source(), 'run python -m steer_model._kernelgen'


def test_driver_structure_reproduces_the_closed_loop_driver_torque():
    # The driver structure takes the measured wheel angle as an input, so the
    # remnant that acts on the column is not in its model: fed with a closed-loop
    # run's signals it returns the driver's own torque x_3, i.e. the measured
    # torque minus the remnant.  The lateral error and wheel angle are
    # continuous, so with a first-order hold on every input (the closed loop
    # holds curvature, wind and remnant the same way) this holds to second
    # order in dt.
    spec = get_driver('smooth')
    signals = make_scenario('mixed-road').sample(60.0, seed=1, remnant_std=0.2)
    run = closed_loop_run(spec, signals=signals)
    inputs = np.column_stack([run.curvature, run.lateral_error, run.wheel_angle])
    y = simulate(spec.values, inputs, 0.01, structure='driver', hold='foh')
    driver_torque = run.torque - signals.remnant_torque
    error = y[:, 0] - driver_torque
    assert np.sqrt(np.mean(error ** 2)) < 5e-4 * np.std(driver_torque)
    # held constant over each sample instead, the same signals are 1 % off
    held = simulate(spec.values, inputs, 0.01, structure='driver')
    assert np.sqrt(np.mean((held[:, 0] - driver_torque) ** 2)) > 20 * np.sqrt(
        np.mean(error ** 2))
    np.testing.assert_array_equal(y[:, 1], inputs[:, 2])       # passed through
    # The thesis's structure, by contrast, sees the remnant's effect on the
    # heading as model error: far worse on the same data.
    ident = simulate(spec.values, run.inputs(), 0.01, structure='ident')
    assert np.sqrt(np.mean((ident[:, 0] - driver_torque) ** 2)) > 0.3 * np.std(driver_torque)


def test_driver_structure_is_the_identification_structure_without_the_column():
    system = build_system(TABLE_2_2, structure='driver')
    ident = build_system(TABLE_2_2, structure='ident')
    assert system.A.shape == (6, 6) and system.B.shape == (6, 3)
    assert system.input_names == ('curvature', 'lateral_error', 'wheel_angle')
    # the vehicle and driver rows are the identification structure's
    keep = [0, 1, 2, 5, 6, 7]
    np.testing.assert_array_equal(system.A, ident.A[np.ix_(keep, keep)])
    np.testing.assert_array_equal(system.B[:, 2], ident.A[keep, 3])
    # the heading error integrates the yaw rate driven by the measured angle: one
    # structural zero eigenvalue, the rest stable for Table 2-2
    eigenvalues = np.sort(np.linalg.eigvals(system.A).real)
    assert eigenvalues[-1] == pytest.approx(0.0, abs=1e-12)
    assert eigenvalues[-2] < 0


def test_serial_and_structured_kernels_give_the_dense_kernels_outputs_bitwise():
    import importlib
    simulate_module = importlib.import_module('steer_model.simulate')
    from steer_model._kernels import KERNELS, SERIAL_KERNELS, STRUCTURED_KERNELS
    rng = np.random.default_rng(8)
    # every shape: the members of a batch in threads or in the calling thread
    for shape, parallel in KERNELS.items():
        n, m, p = shape
        Ad = rng.standard_normal((3, n, n)) * 0.3 / n
        Bd = rng.standard_normal((3, n, m))
        C, D = rng.standard_normal((p, n)), rng.standard_normal((p, m))
        u, x0 = rng.standard_normal((1, 500, m)), rng.standard_normal((3, n))
        targets, weights = rng.standard_normal((500, p)), rng.random(500)
        outputs = []
        for kernel in (parallel, SERIAL_KERNELS[shape]):
            y, sse = np.empty((3, 500, p)), np.empty((3, p))
            kernel(Ad, Bd, C, D, u, x0, y, targets, weights, sse)
            outputs.append((y, sse))
        np.testing.assert_array_equal(outputs[0][0], outputs[1][0])
        np.testing.assert_array_equal(outputs[0][1], outputs[1][1])
    # a system with the regressor filters' pattern: lsim takes the structured kernel,
    # with the dense kernel's outputs to the last bit
    pattern = STRUCTURED_KERNELS[(8, 6, 4)][0]
    masks = {k: np.array([[c == '1' for c in row] for row in pattern[k]]) for k in 'ABCD'}
    A = np.where(masks['A'], rng.uniform(-1.0, -0.1, (8, 8)), 0.0)
    B = rng.standard_normal((8, 3)) * masks['B'][:, :3]
    system = discretize(StateSpace(A[None].repeat(5, 0), B[None].repeat(5, 0),
                                   masks['C'].astype(float), np.zeros((4, 3)), None,
                                   tuple('x%d' % i for i in range(8)), ('a', 'b', 'c'),
                                   ('p', 'q', 'r', 's')), 0.01, 'foh')
    inputs = rng.standard_normal((2000, 3)).cumsum(axis=0)
    assert simulate_module._structured_kernel(
        system.A, np.concatenate([system.B, system.B_next], axis=-1), system.C,
        np.zeros((4, 6)), False) is STRUCTURED_KERNELS[(8, 6, 4)][1]
    structured = lsim(system, inputs)
    one = lsim(_member(system, 0), inputs)      # a batch of one: the serial kernel
    saved = dict(STRUCTURED_KERNELS)
    STRUCTURED_KERNELS.clear()
    try:
        dense = lsim(system, inputs)
        dense_one = lsim(_member(system, 0), inputs)
    finally:
        STRUCTURED_KERNELS.update(saved)
    np.testing.assert_array_equal(structured, dense)
    np.testing.assert_array_equal(one, dense_one)
    # a system that breaks the pattern gets the dense kernel
    broken = dataclasses.replace(system, A=system.A + 1e-9)
    assert simulate_module._structured_kernel(
        broken.A, np.concatenate([broken.B, broken.B_next], axis=-1), broken.C,
        np.zeros((4, 6)), True) is None
    np.testing.assert_allclose(lsim(broken, inputs), dense, rtol=1e-3, atol=1e-3)


def _member(system, index):
    """Member ``index`` of a batched system, as a batch of one."""
    return dataclasses.replace(system, A=system.A[index:index + 1], B=system.B[index:index + 1],
                               B_next=system.B_next[index:index + 1])
