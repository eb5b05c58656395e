"""Making data sets: closed-loop runs and identification-structure runs.

The thesis made its step-1 data by driving the identification structure with
a recorded curvature and a *reference lateral error* (section 2-3).  Here the
reference lateral error comes from a closed-loop run of a lane-keeping driver
on the same road (:func:`thesis_step1_data`), because the thesis's own set is
not closed-loop stable.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from .io import SignalTable
from .parameters import VehicleParameters
from .profiles import DriverSpec, get_driver
from .salvucci_gray import SalvucciGrayParameters, salvucci_gray_system
from .scenarios import ScenarioSignals, make_scenario
from .simulate import discretize, lsim, simulate
from .stability import require_stable
from .statespace import build_system

__all__ = [
    'closed_loop_system_for',
    'closed_loop_run',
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
    """
    spec = get_driver(driver) if isinstance(driver, str) else driver
    if signals is None:
        signals = make_scenario(scenario).sample(duration, dt, seed, remnant_std)
    system = discretize(closed_loop_system_for(spec, vehicle), dt)
    y = lsim(system, signals.closed_loop_inputs())
    return SignalTable(signals.t.copy(), signals.curvature.copy(), y[:, 2].copy(),
                       y[:, 0].copy(), y[:, 1].copy())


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
