"""Typed parameter objects for the vehicle and the cybernetic driver.

All quantities are SI.  Symbols follow the thesis (G. Xin, TU Delft, 2016),
Table 2-1 (vehicle) and Section 2-2-3 (driver).  See ``docs/model.md``.
"""

from __future__ import annotations

import dataclasses
import json
import math
from importlib import resources
from typing import Mapping, Sequence

import numpy as np

__all__ = [
    'VehicleParameters',
    'FULL_PARAMETER_NAMES',
    'SIMPLIFIED_PARAMETER_NAMES',
    'PARAMETER_UNITS',
    'PARAMETER_DESCRIPTIONS',
    'T_N_DEFAULT',
    'thesis_tables',
    'parameter_names',
    'as_parameter_array',
    'parse_parameter_string',
    'validate_driver_parameters',
    'COMBINATION_NAMES',
    'identifiable_combinations',
]

#: Names of the seven parameters of the full cybernetic driver (Eq. 2-16 to 2-21).
FULL_PARAMETER_NAMES = ('K_p', 'K_c', 'T_I', 'T_L', 'tau_p', 'K_r', 'K_t')
#: Names of the five parameters of the simplified driver (thesis section 3-4).
SIMPLIFIED_PARAMETER_NAMES = ('K_p', 'K_c', 'T_I', 'T_L', 'tau_p')

PARAMETER_UNITS = {
    'K_p': '-',        # anticipatory gain on the far angle, Eq. 2-16 (N.m/rad after G)
    'K_c': '-',        # compensatory gain on the near angle, Eq. 2-17
    'T_I': 's',        # compensatory lag time constant, Eq. 2-17
    'T_L': 's',        # compensatory lead time constant, Eq. 2-17
    'tau_p': 's',      # visual processing delay, Eq. 2-18
    'K_r': 'N.m.s/(m.rad)',  # internal model of column stiffness per speed, Eq. 2-19
    'K_t': 'N.m/rad',  # haptic (stiffness) feedback gain, Eq. 2-20
}

PARAMETER_DESCRIPTIONS = {
    'K_p': 'anticipatory gain on the far-point angle (Eq. 2-16)',
    'K_c': 'compensatory gain on the near-point angle (Eq. 2-17)',
    'T_I': 'compensatory lag time constant (Eq. 2-17)',
    'T_L': 'compensatory lead time constant (Eq. 2-17)',
    'tau_p': 'visual processing delay, first-order Pade (Eq. 2-18)',
    'K_r': 'internal model of steering-column stiffness, times V_x (Eq. 2-19)',
    'K_t': 'neuromuscular reflex (haptic feedback) gain (Eq. 2-20)',
}

#: Neuromuscular time constant T_N (Eq. 2-21), fixed as in the thesis.
T_N_DEFAULT = 0.1


@dataclasses.dataclass(frozen=True)
class VehicleParameters:
    """Single-track vehicle, steering column and road-view geometry (Table 2-1).

    Parameters
    ----------
    V_x : float
        Longitudinal speed [m/s].
    m : float
        Vehicle mass [kg].
    C_alpha_f, C_alpha_r : float
        Front and rear tyre cornering stiffness per tyre [N/rad] (Eq. 2-5, 2-6).
    I_z : float
        Yaw moment of inertia [kg m^2] (the thesis prints kg m^3, a typo).
    l_f, l_r : float
        Distance of the front and rear axle to the centre of gravity [m].
    J_w : float
        Steering-wheel rotational inertia [kg m^2] (Eq. 2-11).
    K_w : float
        Steering-column stiffness [N m/rad] (Eq. 2-11).
    B_w : float
        Steering-column damping [N m s/rad] (Eq. 2-11).
    S_r : float
        Steering ratio, steering-wheel angle over road-wheel angle [-].
    l_p : float
        Near-point look-ahead distance [m] (Eq. 2-13).
    D_far : float
        Far-point distance [m] (Eq. 2-14).
    T_N : float
        Neuromuscular time constant of the driver's arm [s] (Eq. 2-21).
    name : str
        Name of the vehicle (a vehicle file's ``name``, see
        :mod:`steer_model.vehicles`); empty for parameters made in code.
        :attr:`label` names the thesis's car when every value is Table 2-1's.
    """

    V_x: float = 25.0
    m: float = 1600.0
    C_alpha_f: float = 30000.0
    C_alpha_r: float = 30000.0
    I_z: float = 3136.0
    l_f: float = 1.4
    l_r: float = 1.4
    J_w: float = 0.2
    K_w: float = 4.2
    B_w: float = 1.0
    S_r: float = 15.0
    l_p: float = 5.0
    D_far: float = 20.0
    T_N: float = T_N_DEFAULT
    name: str = ''

    def __post_init__(self):
        if not isinstance(self.name, str):
            raise ValueError(f'vehicle name must be a string, got {self.name!r}')
        for field in dataclasses.fields(self):
            if field.name == 'name':
                continue
            value = getattr(self, field.name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(
                    f'vehicle parameter {field.name} must be a finite number, got {value!r}')
            if value <= 0.0:
                raise ValueError(
                    f'vehicle parameter {field.name} must be positive, got {value!r}')

    @property
    def label(self) -> str:
        """The vehicle's name; ``'thesis-sedan'`` or ``'custom'`` for an unnamed one.

        An unnamed vehicle whose every value except ``V_x`` is Table 2-1's is
        the thesis's car.
        """
        if self.name:
            return self.name
        reference = VehicleParameters(V_x=self.V_x)
        same = all(getattr(self, f.name) == getattr(reference, f.name)
                   for f in dataclasses.fields(self) if f.name != 'name')
        return 'thesis-sedan' if same else 'custom'

    def numeric_dict(self) -> dict:
        """Return the numeric fields by name (without ``name``)."""
        return {f.name: float(getattr(self, f.name)) for f in dataclasses.fields(self)
                if f.name != 'name'}

    @property
    def wheelbase(self) -> float:
        """Wheelbase l_f + l_r [m]."""
        return self.l_f + self.l_r

    def replace(self, **changes) -> 'VehicleParameters':
        """Return a copy with some fields changed (e.g. ``V_x=20``)."""
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict:
        """Return the parameters as a plain ``dict``."""
        return dataclasses.asdict(self)


def thesis_tables() -> dict:
    """Return the thesis reference tables shipped as package data.

    Returns
    -------
    dict
        Keys ``table_2_1_vehicle``, ``table_2_2_known_set``, ``table_3_1_bounds``
        (``lower``/``upper``) and ``table_3_3_simplified_sets`` (``set-1`` ...
        ``set-5``; the fourth set's K_c typo corrected, see ``notes``).
    """
    text = resources.files('steer_model').joinpath('data/thesis_tables.json').read_text()
    return json.loads(text)


def parameter_names(model: str) -> tuple:
    """Parameter names of a driver model, ``'full'`` or ``'simplified'``."""
    if model == 'full':
        return FULL_PARAMETER_NAMES
    if model == 'simplified':
        return SIMPLIFIED_PARAMETER_NAMES
    raise ValueError(f"unknown model {model!r}: expected 'full' or 'simplified'")


def as_parameter_array(values, model: str = 'full') -> np.ndarray:
    """Convert parameters to a float array of shape ``(..., n_parameters)``.

    Parameters
    ----------
    values : mapping or array_like
        A mapping from name to value (all names of ``model`` required), or an
        array whose last axis is ordered as :func:`parameter_names`.
    model : {'full', 'simplified'}
        Which driver model the parameters belong to.
    """
    names = parameter_names(model)
    if isinstance(values, Mapping):
        missing = [n for n in names if n not in values]
        if missing:
            raise ValueError(f'missing driver parameter(s) {", ".join(missing)} '
                             f'for the {model} model')
        extra = [k for k in values if k not in names]
        if extra:
            raise ValueError(f'unknown driver parameter(s) {", ".join(extra)} '
                             f'for the {model} model (expected {", ".join(names)})')
        return np.array([float(values[n]) for n in names])
    array = np.asarray(values, dtype=float)
    if array.shape[-1:] != (len(names),):
        raise ValueError(f'the {model} model has {len(names)} parameters '
                         f'({", ".join(names)}); got an array of shape {array.shape}')
    return array


def parse_parameter_string(text: str) -> dict:
    """Parse ``'K_p=0.1,K_c=7.8,...'`` into a dict of floats."""
    result = {}
    for item in text.split(','):
        item = item.strip()
        if not item:
            continue
        if '=' not in item:
            raise ValueError(f'expected NAME=VALUE, got {item!r}')
        name, _, value = item.partition('=')
        try:
            result[name.strip()] = float(value)
        except ValueError:
            raise ValueError(f'parameter {name.strip()!r} has a non-numeric value '
                             f'{value.strip()!r}') from None
    if not result:
        raise ValueError('no parameters given')
    return result


def validate_driver_parameters(params, names: Sequence[str] = FULL_PARAMETER_NAMES) -> None:
    """Raise ``ValueError`` with the reason when a parameter set is invalid.

    Invalid means NaN or infinite values, non-positive time constants
    (``T_I``, ``T_L``, ``tau_p``) or negative gains.
    """
    array = np.atleast_2d(np.asarray(params, dtype=float))
    for column, name in enumerate(names):
        values = array[..., column]
        if not np.all(np.isfinite(values)):
            raise ValueError(f'driver parameter {name} is not finite ({values.ravel()[0]!r})')
        if name in ('T_I', 'T_L', 'tau_p'):
            if np.any(values <= 0.0):
                raise ValueError(f'driver parameter {name} is a time constant and must be '
                                 f'positive, got {values.min()!r}')
        elif np.any(values < 0.0):
            raise ValueError(f'driver parameter {name} is a gain and must not be negative, '
                             f'got {values.min()!r}')


#: Names of the identifiable combinations of the full model at constant speed.
COMBINATION_NAMES = ('G*K_p', 'G*K_c', 'K_t')


def identifiable_combinations(values, V_x: float) -> dict:
    """Compute the identifiable combinations of the full model at constant speed.

    The full model's outputs depend on K_p, K_c, K_r and K_t only through
    ``G K_p``, ``G K_c`` and ``K_t`` with ``G = K_r V_x + K_t`` (the gain of
    the delayed visual command, Eq. A-11); see ``docs/model.md``.

    Parameters
    ----------
    values : mapping
        Full-model parameters by name.
    V_x : float
        Speed [m/s].

    Returns
    -------
    dict
        ``{'G*K_p': ..., 'G*K_c': ..., 'K_t': ...}``.
    """
    G = values['K_r'] * V_x + values['K_t']
    return {'G*K_p': G * values['K_p'], 'G*K_c': G * values['K_c'], 'K_t': values['K_t']}
