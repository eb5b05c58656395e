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
from .parameters import VehicleParameters
from .profiles import DriverSpec, get_driver
from .salvucci_gray import SalvucciGrayParameters, salvucci_gray_system
from .scenarios import ScenarioSignals, gust_force, make_scenario, remnant_torque
from .simulate import discretize, lsim, simulate
from .stability import require_stable
from .statespace import CLOSED_INPUT_HOLD, build_system

__all__ = [
    'closed_loop_system_for',
    'closed_loop_run',
    'DriveTruth',
    'remnant_drive',
    'gust_series',
    'identification_run',
    'thesis_step1_data',
]


def closed_loop_system_for(driver: DriverSpec, vehicle: Optional[VehicleParameters] = None):
    """Continuous closed-loop system of a named or explicit driver.

    Raises ``ValueError`` (:class:`~steer_model.stability.UnstableModelError`)
    when the driver does not keep the lane stably.
    """
    if driver.model == 'salvucci-gray':
        params = SalvucciGrayParameters(**driver.values)
        system = salvucci_gray_system(params, vehicle)
        worst = np.linalg.eigvals(system.A).real.max()
        if worst >= 0:
            raise ValueError(f'two-point driver parameters give an unstable closed loop '
                             f'(largest eigenvalue real part {worst:+.3f} 1/s)')
        return system
    require_stable(driver.values, vehicle, driver.model, 'closed')
    return build_system(driver.values, vehicle, driver.model, 'closed')


def closed_loop_run(driver, scenario: str = 'curvy-road', duration: Optional[float] = None,
                    dt: float = 0.01, seed: int = 0, remnant_std: float = 0.0,
                    vehicle: Optional[VehicleParameters] = None,
                    signals: Optional[ScenarioSignals] = None) -> SignalTable:
    """Simulate closed-loop lane keeping and return the four signals.

    Parameters
    ----------
    driver : DriverSpec or str
        A closed-loop-stable driver (name or spec).
    scenario : str
        Name of a built-in scenario (ignored when ``signals`` is given).
    duration, dt, seed, remnant_std
        See :meth:`steer_model.scenarios.Scenario.sample`.
    signals : ScenarioSignals, optional
        Pre-sampled scenario signals.

    Notes
    -----
    The curvature, wind force and remnant are continuous signals, held
    between samples by a first-order hold; an assist torque would be held
    constant (:data:`steer_model.statespace.CLOSED_INPUT_HOLD`).
    """
    spec = get_driver(driver) if isinstance(driver, str) else driver
    if signals is None:
        signals = make_scenario(scenario).sample(duration, dt, seed, remnant_std)
    system = discretize(closed_loop_system_for(spec, vehicle), dt, CLOSED_INPUT_HOLD)
    y = lsim(system, signals.closed_loop_inputs())
    return SignalTable(signals.t.copy(), signals.curvature.copy(), y[:, 2].copy(),
                       y[:, 0].copy(), y[:, 1].copy())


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
                  remnant_bandwidth: float = 2.0):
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

    Returns
    -------
    (SignalTable, DriveTruth)
    """
    if not 0.0 <= remnant_share < 1.0:
        raise ValueError(f'remnant_share must be in [0, 1), got {remnant_share!r}')
    spec = get_driver(driver) if isinstance(driver, str) else driver
    base = make_scenario(scenario).sample(duration, dt, seed, 0.0)
    t = base.t
    force = gust_series(t, gust_amplitude, np.random.default_rng([seed, 4]))
    unit = remnant_torque(t, 1.0, remnant_bandwidth, np.random.default_rng([seed, 3]))
    system = discretize(closed_loop_system_for(spec, vehicle), dt, CLOSED_INPUT_HOLD)
    zeros = np.zeros_like(t)
    forced = lsim(system, np.column_stack([base.curvature, force, zeros, zeros]))[:, 0]
    response = lsim(system, np.column_stack([zeros, zeros, unit, zeros]))[:, 0]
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
    signals = ScenarioSignals(t, base.curvature, force, remnant, base.speed)
    run = closed_loop_run(spec, signals=signals, dt=dt, vehicle=vehicle)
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
