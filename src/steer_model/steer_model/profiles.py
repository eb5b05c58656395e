"""Named drivers: the thesis's parameter sets and closed-loop-stable profiles.

The thesis's sets (Table 2-2, Table 3-3) are *not* closed-loop stable with
Table 2-1 (largest eigenvalue real part +0.36 1/s for Table 2-2): they are
drivers of the identification structure, where the measured lateral error is
an input.  A simulator needs lane-keeping drivers, so the profiles below were
chosen by a seeded search of the Table 3-1 box (log-uniform samples; about 8 %
are closed-loop stable), keeping candidates whose slowest closed-loop pole
has real part below -0.25 1/s and whose lateral error on ``curvy-road`` stays
below 0.8 m, then rounded.  They span distinct styles.
"""

from __future__ import annotations

import dataclasses
from typing import Dict, Optional

import numpy as np

from .parameters import (FULL_PARAMETER_NAMES, parameter_names, parse_parameter_string,
                         thesis_tables)

__all__ = [
    'DriverSpec',
    'SIMULATOR_PROFILES',
    'driver_names',
    'simulator_profile_names',
    'get_driver',
    'parse_driver',
    'DIFFERENT_DRIVER_NAME',
    'random_driver',
]

#: Name of the non-cybernetic driver (Salvucci & Gray two-point steering).
DIFFERENT_DRIVER_NAME = 'salvucci-gray'


@dataclasses.dataclass(frozen=True)
class DriverSpec:
    """A named driver: which model it is and its parameter values.

    Attributes
    ----------
    name : str
    model : {'full', 'simplified', 'salvucci-gray'}
    values : dict
        Parameter values by name (empty for ``salvucci-gray``, whose
        defaults are in :class:`steer_model.salvucci_gray.SalvucciGrayParameters`).
    description : str
    closed_loop_stable : bool
        Whether it keeps the lane with the default vehicle.
    """

    name: str
    model: str
    values: Dict[str, float]
    description: str
    closed_loop_stable: bool

    def vector(self) -> np.ndarray:
        """Parameter values ordered as :func:`parameter_names` of ``model``."""
        return np.array([self.values[n] for n in parameter_names(self.model)])


def _full(values):
    return dict(zip(FULL_PARAMETER_NAMES, values))


SIMULATOR_PROFILES: Dict[str, DriverSpec] = {
    'smooth': DriverSpec(
        'smooth', 'full', _full([0.19, 1.7, 0.6, 2.2, 0.07, 11.5, 12.0]),
        'anticipatory: strong lead (T_L/T_I = 3.7), high internal-model gain K_r, calm', True),
    'tight': DriverSpec(
        'tight', 'full', _full([0.6, 8.0, 0.37, 1.15, 0.01, 1.7, 8.6]),
        'compensatory: high near-point gain, short delay, small lateral error', True),
    'relaxed': DriverSpec(
        'relaxed', 'full', _full([0.41, 2.1, 0.37, 2.0, 0.09, 2.4, 7.7]),
        'relaxed: low gains and a long processing delay, cuts corners (larger error)', True),
    'stiff': DriverSpec(
        'stiff', 'full', _full([2.4, 27.0, 0.37, 1.4, 0.09, 0.6, 18.7]),
        'stiff arm: high neuromuscular reflex gain K_t, small K_r', True),
}


def _thesis_drivers() -> Dict[str, DriverSpec]:
    tables = thesis_tables()
    drivers = {
        'table-2-2': DriverSpec('table-2-2', 'full', dict(tables['table_2_2_known_set']),
                                'thesis Table 2-2, the known full-model set (identification '
                                'structure only: not closed-loop stable)', False),
    }
    for key, values in tables['table_3_3_simplified_sets'].items():
        name = f'table-3-3-{key}'
        drivers[name] = DriverSpec(name, 'simplified', dict(values),
                                   f'thesis Table 3-3 {key}, simplified model '
                                   '(identification structure only)', False)
    return drivers


def _all_drivers() -> Dict[str, DriverSpec]:
    drivers = dict(SIMULATOR_PROFILES)
    drivers.update(_thesis_drivers())
    drivers[DIFFERENT_DRIVER_NAME] = DriverSpec(
        DIFFERENT_DRIVER_NAME, 'salvucci-gray', {},
        'not the cybernetic model: Salvucci & Gray two-point steering with an arm servo '
        '(closed loop only)', True)
    return drivers


def driver_names() -> list:
    """Every named driver (thesis sets, simulator profiles, the different driver)."""
    return sorted(_all_drivers())


def simulator_profile_names() -> list:
    """List the closed-loop-stable cybernetic profiles for the simulator."""
    return sorted(SIMULATOR_PROFILES)


def get_driver(name: str) -> DriverSpec:
    """Return the named driver (``ValueError`` listing the names if unknown)."""
    drivers = _all_drivers()
    try:
        return drivers[name]
    except KeyError:
        raise ValueError(f'unknown driver {name!r}; known: {", ".join(sorted(drivers))}, '
                         'or explicit values K_p=..,K_c=..,...') from None


def parse_driver(text: str, model: Optional[str] = None) -> DriverSpec:
    """Parse a ``--driver`` argument: a name or ``K_p=..,K_c=..,...`` values.

    Explicit values with all seven names give a full-model driver, with the
    five simplified names a simplified one (or as ``model`` says).
    """
    if '=' not in text:
        return get_driver(text.strip())
    values = parse_parameter_string(text)
    if model is None:
        model = 'full' if ('K_r' in values or 'K_t' in values) else 'simplified'
    names = parameter_names(model)
    missing = [n for n in names if n not in values]
    unknown = [k for k in values if k not in names]
    if missing or unknown:
        problems = []
        if missing:
            problems.append(f'missing {", ".join(missing)}')
        if unknown:
            problems.append(f'unknown {", ".join(unknown)}')
        raise ValueError(f'driver values for the {model} model: {"; ".join(problems)} '
                         f'(expected {", ".join(names)})')
    return DriverSpec('custom', model, values, 'explicit values', False)


def random_driver(rng: np.random.Generator, vehicle=None, margin: float = 0.25,
                  max_lateral_error: float = 0.8, max_tries: int = 20000) -> DriverSpec:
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

    Returns
    -------
    DriverSpec
        Named ``random``, model ``'full'``.
    """
    from .stability import max_real_eigenvalue

    table = thesis_tables()['table_3_1_bounds']
    floors = {'K_p': 1e-2, 'K_c': 1e-1, 'T_I': 0.1, 'T_L': 0.1, 'tau_p': 5e-3,
              'K_r': 1e-1, 'K_t': 1.0}
    lower = np.log([max(float(table['lower'][n]), floors[n]) for n in FULL_PARAMETER_NAMES])
    upper = np.log([float(table['upper'][n]) for n in FULL_PARAMETER_NAMES])
    from .datasets import closed_loop_run

    for _ in range(max_tries):
        candidate = np.exp(rng.uniform(lower, upper))
        if not max_real_eigenvalue(candidate, vehicle, 'full', 'closed') < -margin:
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
