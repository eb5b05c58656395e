"""Making data sets: closed-loop runs and identification-structure runs.

The thesis made its step-1 data by driving the identification structure with
a recorded curvature and a *reference lateral error* (section 2-3).  Here the
reference lateral error comes from a closed-loop run of a lane-keeping driver
on the same road (:func:`thesis_step1_data`), because the thesis's own set is
not closed-loop stable.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np

from .io import SignalTable
from .lpv import check_speed, discretize_varying, is_constant_speed, lsim_varying, speed_basis
from .parameters import FULL_PARAMETER_NAMES, VehicleParameters, thesis_tables
from .profiles import DriverSpec, get_driver
from .salvucci_gray import SalvucciGrayParameters, salvucci_gray_system
from .scenarios import ScenarioSignals, gust_force, make_scenario, remnant_torque
from .simulate import discretize, lsim, simulate
from .stability import max_real_eigenvalue, require_stable
from .statespace import CLOSED_INPUT_HOLD, build_system

__all__ = [
    'closed_loop_system_for',
    'closed_loop_run',
    'closed_loop_simulation',
    'sensor_signals',
    'DriveTruth',
    'remnant_drive',
    'gust_series',
    'random_driver',
    'identification_run',
    'thesis_step1_data',
]


def closed_loop_system_for(driver: DriverSpec, vehicle: Optional[VehicleParameters] = None,
                           wind_lever_arm: float = 0.0, check: bool = True):
    """Continuous closed-loop system of a named or explicit driver.

    Raises ``ValueError`` (:class:`~steer_model.stability.UnstableModelError`)
    when the driver does not keep the lane stably at the vehicle's ``V_x``
    (``check``).  ``wind_lever_arm`` [m]: where the lateral force acts ahead of
    the centre of gravity (:func:`steer_model.statespace.build_system`).
    """
    if driver.model == 'salvucci-gray':
        params = SalvucciGrayParameters(**driver.values)
        system = salvucci_gray_system(params, vehicle, wind_lever_arm)
        worst = np.linalg.eigvals(system.A).real.max()
        if check and worst >= 0:
            raise ValueError(f'two-point driver parameters give an unstable closed loop '
                             f'(largest eigenvalue real part {worst:+.3f} 1/s)')
        return system
    if check:
        require_stable(driver.values, vehicle, driver.model, 'closed')
    return build_system(driver.values, vehicle, driver.model, 'closed',
                        wind_lever_arm=wind_lever_arm)


def _check_stable_over(spec: DriverSpec, vehicle: VehicleParameters, speeds: np.ndarray,
                       wind_lever_arm: float, basis) -> None:
    """Refuse a driver whose closed loop is unstable at any of ``speeds`` (frozen)."""
    A, _ = basis.matrices(speeds)
    worst = np.linalg.eigvals(A).real.max(axis=-1)
    if np.any(worst >= 0):
        k = int(np.argmax(worst))
        raise ValueError(f'the driver does not keep the lane stably at {speeds[k]:.4g} m/s '
                         f'(closed-loop eigenvalue real part {worst[k]:+.3f} 1/s); it is '
                         f'stable only at some of the speeds {speeds.min():.4g} to '
                         f'{speeds.max():.4g} m/s')


def closed_loop_simulation(spec: DriverSpec, inputs: np.ndarray, dt: float, speed=None,
                           vehicle: Optional[VehicleParameters] = None,
                           wind_lever_arm: float = 0.0):
    """Simulate the closed loop; return outputs (N, 3), states (N, n) and the speed (N,).

    At a constant speed (``speed`` ``None`` or constant) the time-invariant
    system at that speed; otherwise frozen-speed LPV (:mod:`steer_model.lpv`),
    after checking that the driver keeps the lane stably at every speed of the
    run.  Inputs :data:`~steer_model.statespace.CLOSED_INPUTS`, held as
    :data:`~steer_model.statespace.CLOSED_INPUT_HOLD`.
    """
    vehicle = vehicle or VehicleParameters()
    n = inputs.shape[0]
    speed = np.full(n, vehicle.V_x) if speed is None else check_speed(speed, n)
    if is_constant_speed(speed):
        v = vehicle if speed[0] == vehicle.V_x else vehicle.replace(V_x=float(speed[0]))
        system = discretize(closed_loop_system_for(spec, v, wind_lever_arm), dt,
                            CLOSED_INPUT_HOLD)
        y = lsim(system, inputs)
        states_system = dataclasses.replace(
            system, C=np.eye(system.A.shape[0]), D=np.zeros((system.A.shape[0], 4)))
        states = lsim(states_system, inputs)
        return y, states, speed
    basis = speed_basis(lambda v: closed_loop_system_for(spec, v, wind_lever_arm, False),
                        vehicle)
    distinct = np.unique(np.concatenate([speed, 0.5 * (speed[:-1] + speed[1:])]))
    _check_stable_over(spec, vehicle, distinct, wind_lever_arm, basis)
    system = discretize_varying(basis, speed, dt, CLOSED_INPUT_HOLD)
    y, states = lsim_varying(system, inputs, return_states=True)
    return y, states, speed


def sensor_signals(states: np.ndarray, speed: np.ndarray, inputs: np.ndarray,
                   vehicle: Optional[VehicleParameters] = None) -> dict:
    """Return the vehicle sensors of a closed-loop run, noise-free (``SENSOR_SIGNALS``).

    ``states`` of the closed loop (the cybernetic driver's or the two-point
    driver's: ``V_y, r, psi_L, delta_sw`` first), ``speed`` (N,) [m/s],
    ``inputs`` (N, 4) (:data:`~steer_model.statespace.CLOSED_INPUTS`).  The
    lateral acceleration at the centre of gravity is ``V_y' + V_x r``
    [m/s^2], ``V_y'`` from Eq. 2-9 with the wind force.
    """
    v = vehicle or VehicleParameters()
    V_y, r, psi_L, delta = states[:, 0], states[:, 1], states[:, 2], states[:, 3]
    V = np.asarray(speed, dtype=float)
    C_f, C_r, l_f, l_r, m = v.C_alpha_f, v.C_alpha_r, v.l_f, v.l_r, v.m
    V_y_rate = (-2.0 * (C_f + C_r) / (m * V) * V_y
                + (-V - 2.0 * (C_f * l_f - C_r * l_r) / (m * V)) * r
                + 2.0 * C_f / (m * v.S_r) * delta + inputs[:, 1] / m)
    return {'speed': V.copy(), 'yaw_rate': r.copy(), 'heading_error': psi_L.copy(),
            'lateral_acceleration': V_y_rate + V * r}


def closed_loop_run(driver, scenario: str = 'curvy-road', duration: Optional[float] = None,
                    dt: float = 0.01, seed: int = 0, remnant_std: float = 0.0,
                    vehicle: Optional[VehicleParameters] = None,
                    signals: Optional[ScenarioSignals] = None, sensors: bool = False,
                    wind_lever_arm: float = 0.0, speed=None) -> SignalTable:
    """Simulate closed-loop lane keeping and return the signals.

    Parameters
    ----------
    driver : DriverSpec or str
        A closed-loop-stable driver (name or spec).
    scenario : str
        Name of a built-in scenario (ignored when ``signals`` is given).
    duration, dt, seed, remnant_std
        See :meth:`steer_model.scenarios.Scenario.sample`.
    vehicle : VehicleParameters, optional
        The car; its ``V_x`` is replaced by the scenario's speed.
    signals : ScenarioSignals, optional
        Pre-sampled scenario signals.  Their ``speed`` (a profile) is the
        car's speed; a speed that changes makes the run frozen-speed LPV
        (:mod:`steer_model.lpv`).
    sensors : bool
        Also return the sensors a car measures, noise-free: ``speed``,
        ``yaw_rate``, ``heading_error``, ``lateral_acceleration``
        (:func:`sensor_signals`); the table then has every optional column.
        A run whose speed changes always has ``speed``.  A constant
        scenario speed is only a default: the vehicle's ``V_x`` drives.
    wind_lever_arm : float
        Where the wind force acts ahead of the centre of gravity [m].
    speed : float or array_like, shape (N,), optional
        The speed [m/s], constant or a profile: overrides the scenario's and
        the vehicle's.

    Notes
    -----
    The curvature, wind force and remnant are continuous signals, held
    between samples by a first-order hold; an assist torque would be held
    constant (:data:`steer_model.statespace.CLOSED_INPUT_HOLD`).
    """
    spec = get_driver(driver) if isinstance(driver, str) else driver
    if signals is None:
        signals = make_scenario(scenario).sample(duration, dt, seed, remnant_std)
    vehicle = vehicle or VehicleParameters()
    inputs = signals.closed_loop_inputs()
    # a constant scenario speed is a default: the vehicle's V_x drives (as it always
    # has); a speed profile drives the run, and an explicit speed overrides both
    explicit = speed is not None
    if speed is not None:
        speed = check_speed(np.broadcast_to(np.asarray(speed, dtype=float), signals.t.shape))
        if is_constant_speed(speed):
            vehicle = vehicle.replace(V_x=float(speed[0]))
            speed = None
    elif signals.speed is not None and not is_constant_speed(signals.speed):
        speed = signals.speed
    y, states, speed_used = closed_loop_simulation(spec, inputs, dt, speed, vehicle,
                                                   wind_lever_arm)
    table = SignalTable(signals.t.copy(), signals.curvature.copy(), y[:, 2].copy(),
                        y[:, 0].copy(), y[:, 1].copy())
    if sensors:
        table = table.replace(**sensor_signals(states, speed_used, inputs, vehicle))
    elif speed is not None or explicit:
        table = table.replace(speed=speed_used.copy())
    return table


def gust_series(t: np.ndarray, amplitude: float, rng: np.random.Generator) -> np.ndarray:
    """Lateral wind force [N]: ``1 - cos`` gusts of random sign and size.

    Gusts of 1 to 3 s with peaks between half and all of ``amplitude`` [N],
    separated by 2 to 6 s of calm, the first 2 to 5 s after the start.
    """
    force = np.zeros_like(t)
    if amplitude <= 0 or t.size == 0:
        return force
    start = t[0] + rng.uniform(2.0, 5.0)
    while start < t[-1]:
        length = rng.uniform(1.0, 3.0)
        force += gust_force(t, start, length,
                            rng.choice([-1.0, 1.0]) * amplitude * rng.uniform(0.5, 1.0))
        start += length + rng.uniform(2.0, 6.0)
    return force


@dataclasses.dataclass
class DriveTruth:
    """What made a :func:`remnant_drive`.

    Attributes
    ----------
    driver : DriverSpec
    remnant_share : float
        ``var(remnant) / var(measured torque)`` of the drive.
    remnant_std : float
        Standard deviation of the remnant torque [N m].
    remnant : ndarray (N,)
        Remnant torque [N m].
    lateral_force : ndarray (N,)
        Wind force [N].
    """

    driver: DriverSpec
    remnant_share: float
    remnant_std: float
    remnant: np.ndarray
    lateral_force: np.ndarray


def remnant_drive(driver, remnant_share: float, gust_amplitude: float = 1200.0,
                  scenario: str = 'mixed-road', duration: float = 60.0, dt: float = 0.01,
                  seed: int = 0, vehicle: Optional[VehicleParameters] = None,
                  remnant_bandwidth: float = 2.0, wind_lever_arm: float = 0.0,
                  speed=None, sensors: bool = False):
    """Drive closed loop with the remnant at a given share of the torque variance.

    Real drivers' remnant (control noise) is 10 to 40 % of their output
    variance.  The scenario's road, ``1 - cos`` wind gusts (:func:`gust_series`,
    instead of the scenario's own) and the scenario's remnant shape (white
    noise through a 2nd-order Butterworth low-pass) scaled so that
    ``var(remnant) / var(measured torque) = remnant_share`` exactly (the
    loop is linear: the scale solves a quadratic).

    Parameters
    ----------
    driver : DriverSpec or str
        Closed-loop-stable driver.
    remnant_share : float
        In [0, 1).  Some drivers' reaction to their own remnant caps the
        share below 1; a share beyond the cap raises ``ValueError``.
    gust_amplitude : float
        Largest gust [N] (0: no wind).
    scenario, duration, dt, seed, vehicle, remnant_bandwidth
        As :func:`closed_loop_run` and :func:`steer_model.scenarios.remnant_torque`.
    wind_lever_arm : float
        Where the gusts act ahead of the centre of gravity [m] (0: at it).
    speed : array_like, shape (N,), optional
        A speed profile [m/s] (frozen-speed LPV); default the scenario's speed
        if it has a profile, else the vehicle's ``V_x``.
    sensors : bool
        Return the vehicle sensors too (:func:`closed_loop_run`).

    Returns
    -------
    (SignalTable, DriveTruth)
    """
    if not 0.0 <= remnant_share < 1.0:
        raise ValueError(f'remnant_share must be in [0, 1), got {remnant_share!r}')
    spec = get_driver(driver) if isinstance(driver, str) else driver
    base = make_scenario(scenario).sample(duration, dt, seed, 0.0)
    t = base.t
    if speed is None:
        speed = base.speed
    speed = check_speed(speed, t.size)
    force = gust_series(t, gust_amplitude, np.random.default_rng([seed, 4]))
    unit = remnant_torque(t, 1.0, remnant_bandwidth, np.random.default_rng([seed, 3]))
    vehicle = vehicle or VehicleParameters()
    run_speed = None if is_constant_speed(speed) else speed
    zeros = np.zeros_like(t)
    forced = closed_loop_simulation(spec, np.column_stack([base.curvature, force, zeros, zeros]),
                                    dt, run_speed, vehicle, wind_lever_arm)[0][:, 0]
    response = closed_loop_simulation(spec, np.column_stack([zeros, zeros, unit, zeros]), dt,
                                      run_speed, vehicle, wind_lever_arm)[0][:, 0]
    scale = 0.0
    if remnant_share > 0:
        # share * var(forced + s response) = s**2 var(unit), a quadratic in s
        f, r = forced - forced.mean(), response - response.mean()
        a = np.var(unit) - remnant_share * np.var(response)
        b = -2.0 * remnant_share * float(np.mean(f * r))
        c = -remnant_share * np.var(forced)
        if not a > 0:
            raise ValueError(f'the driver\'s reaction to its own remnant caps the remnant share '
                             f'below {remnant_share:g} (at most '
                             f'{np.var(unit) / np.var(response):.3g})')
        scale = (-b + np.sqrt(b * b - 4.0 * a * c)) / (2.0 * a)
    remnant = scale * unit
    signals = ScenarioSignals(t, base.curvature, force, remnant,
                              speed if run_speed is not None else base.speed)
    run = closed_loop_run(spec, signals=signals, dt=dt, vehicle=vehicle, sensors=sensors,
                          wind_lever_arm=wind_lever_arm, speed=run_speed)
    share = float(np.var(remnant) / np.var(run.torque)) if remnant_share > 0 else 0.0
    return run, DriveTruth(spec, share, float(np.std(remnant)), remnant, force)


def identification_run(params, curvature, lateral_error, dt: float, model: str = 'full',
                       vehicle: Optional[VehicleParameters] = None) -> np.ndarray:
    """Simulate the identification structure; return ``[torque, wheel_angle]`` (N, 2)."""
    inputs = np.column_stack([curvature, lateral_error])
    return simulate(params, inputs, dt, model, 'ident', vehicle)


def thesis_step1_data(params=None, model: str = 'full', scenario: str = 'curvy-road',
                      reference_driver: str = 'smooth', duration: float = 50.0,
                      dt: float = 0.01, seed: int = 0,
                      vehicle: Optional[VehicleParameters] = None) -> SignalTable:
    """Thesis-style data: identification structure driven by recorded signals.

    The curvature is the scenario's; the lateral error is the one a
    closed-loop-stable ``reference_driver`` produces on that road (without
    remnant); torque and wheel angle are the identification structure's
    response with ``params`` (default Table 2-2).
    """
    if params is None:
        params = get_driver('table-2-2').values
    reference = closed_loop_run(reference_driver, scenario, duration, dt, seed, 0.0, vehicle)
    y = identification_run(params, reference.curvature, reference.lateral_error, dt, model,
                           vehicle)
    return SignalTable(reference.t, reference.curvature, reference.lateral_error,
                       y[:, 0].copy(), y[:, 1].copy())


def random_driver(rng: np.random.Generator, vehicle=None, margin: float = 0.25,
                  max_lateral_error: float = 0.8, max_tries: int = 20000,
                  speeds: Optional[tuple] = None) -> DriverSpec:
    """Draw a lane-keeping full-model driver that is none of the named ones.

    The same search as the simulator profiles' (module docstring): every
    parameter log-uniform in the thesis's Table 3-1 box (with positive
    floors, and tau_p at least 5 ms), kept when the closed loop's slowest
    pole has real part below ``-margin`` [1/s] and the lateral error on
    ``curvy-road`` stays within ``max_lateral_error`` [m].

    Parameters
    ----------
    rng : numpy.random.Generator
    vehicle : VehicleParameters, optional
    margin : float
        Required stability margin [1/s].
    max_lateral_error : float
        Largest lateral error on the noise-free ``curvy-road`` [m].
    max_tries : int
    speeds : (float, float), optional
        A speed range [m/s]: the driver must keep the margin at every speed of
        it (nine speeds checked, frozen), for drives whose speed changes.

    Returns
    -------
    DriverSpec
        Named ``random``, model ``'full'``.
    """
    table = thesis_tables()['table_3_1_bounds']
    floors = {'K_p': 1e-2, 'K_c': 1e-1, 'T_I': 0.1, 'T_L': 0.1, 'tau_p': 5e-3,
              'K_r': 1e-1, 'K_t': 1.0}
    lower = np.log([max(float(table['lower'][n]), floors[n]) for n in FULL_PARAMETER_NAMES])
    upper = np.log([float(table['upper'][n]) for n in FULL_PARAMETER_NAMES])
    vehicle = vehicle or VehicleParameters()
    checked = [vehicle] if speeds is None else [
        vehicle.replace(V_x=float(v)) for v in np.linspace(speeds[0], speeds[1], 9)]
    for _ in range(max_tries):
        candidate = np.exp(rng.uniform(lower, upper))
        if not all(max_real_eigenvalue(candidate, v, 'full', 'closed') < -margin
                   for v in checked):
            continue
        values = {n: float(f'{v:.4g}') for n, v in zip(FULL_PARAMETER_NAMES, candidate)}
        spec = DriverSpec('random', 'full', values, 'random lane-keeping driver', True)
        try:
            run = closed_loop_run(spec, 'curvy-road', vehicle=vehicle)
        except ValueError:          # rounding made it unstable
            continue
        if np.max(np.abs(run.lateral_error)) <= max_lateral_error:
            return spec
    raise ValueError(f'no closed-loop-stable driver in {max_tries} draws')
