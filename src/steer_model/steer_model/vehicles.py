"""Vehicle files: the single-track model of one car, by name or from YAML/JSON.

A vehicle file is a mapping with ``name`` and the fields of
:class:`~steer_model.parameters.VehicleParameters` except the speed
(SI units, cornering stiffness *per tyre* as in the thesis's Eq. 2-5, 2-6)::

    name: compact-hatchback
    description: a small front-driven hatchback (optional, free text)
    m: 1250.0            # kg
    C_alpha_f: 38000.0   # N/rad per front tyre
    C_alpha_r: 42000.0   # N/rad per rear tyre
    I_z: 1850.0          # kg m^2
    l_f: 1.02            # m, CG to front axle
    l_r: 1.58            # m, CG to rear axle
    J_w: 0.12            # kg m^2, steering wheel and column
    K_w: 3.5             # N m/rad, column stiffness
    B_w: 0.7             # N m s/rad, column damping
    S_r: 16.0            # steering ratio
    l_p: 5.0             # m, near-point distance of the driver model
    D_far: 20.0          # m, far-point distance of the driver model
    T_N: 0.1             # s, the driver's neuromuscular time constant
    default_speed: 20.0  # m/s, used when no speed is measured or given (optional)

Omitted fields take the thesis's Table 2-1 values (:attr:`VehicleFile.defaulted`
names them, and the tools say so); an unknown key, a value that is not a
number, or one outside :data:`PLAUSIBLE_RANGES` raises
:class:`VehicleFileError` (a ``ValueError``) naming it.  YAML is read with
``yaml.safe_load``, so a JSON file is a vehicle file too.

Shipped vehicles (package data, :func:`vehicle_names`): ``thesis-sedan``
(Table 2-1) and ``compact-hatchback`` (a lighter, understeering car with a
shorter wheelbase and another steering column).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from importlib import resources
from typing import Mapping, Optional, Tuple, Union

from .parameters import VehicleParameters

__all__ = [
    'VehicleFileError',
    'VehicleFile',
    'VEHICLE_FIELDS',
    'PLAUSIBLE_RANGES',
    'vehicle_names',
    'load_vehicle',
    'vehicle_from_mapping',
    'vehicle_to_mapping',
    'vehicle_to_json',
    'vehicle_from_json',
    'understeer_gradient',
]

#: Numeric fields of a vehicle file (``default_speed`` is ``V_x``).
VEHICLE_FIELDS = ('m', 'C_alpha_f', 'C_alpha_r', 'I_z', 'l_f', 'l_r', 'J_w', 'K_w', 'B_w',
                  'S_r', 'l_p', 'D_far', 'T_N', 'default_speed')
_OTHER_KEYS = ('name', 'description')

#: Range [low, high] a value must lie in to describe a road car or a driving
#: simulator's vehicle model (SI).  Beyond it the value is a wrong unit (a mass
#: in tonnes, a stiffness per axle in kN/rad, a length in mm) or not a car.
PLAUSIBLE_RANGES = {
    'm': (100.0, 50000.0),
    'C_alpha_f': (1e3, 1e6),
    'C_alpha_r': (1e3, 1e6),
    'I_z': (20.0, 1e6),
    'l_f': (0.1, 10.0),
    'l_r': (0.1, 10.0),
    'J_w': (0.005, 5.0),
    'K_w': (0.01, 1000.0),
    'B_w': (0.01, 100.0),
    'S_r': (3.0, 50.0),
    'l_p': (0.5, 100.0),
    'D_far': (2.0, 500.0),
    'T_N': (0.01, 1.0),
    'default_speed': (0.5, 100.0),
}

_UNITS = {'m': 'kg', 'C_alpha_f': 'N/rad', 'C_alpha_r': 'N/rad', 'I_z': 'kg m^2', 'l_f': 'm',
          'l_r': 'm', 'J_w': 'kg m^2', 'K_w': 'N m/rad', 'B_w': 'N m s/rad', 'S_r': '-',
          'l_p': 'm', 'D_far': 'm', 'T_N': 's', 'default_speed': 'm/s'}


class VehicleFileError(ValueError):
    """A vehicle file or name that cannot be used, with the reason."""


@dataclasses.dataclass(frozen=True)
class VehicleFile:
    """A vehicle read from a file or a shipped name.

    Attributes
    ----------
    parameters : VehicleParameters
        With ``V_x`` the file's ``default_speed`` (else the thesis's 25 m/s)
        and ``name`` the file's name.
    defaulted : tuple of str
        Fields the file left out, which took the thesis's Table 2-1 values.
    source : str
        The path read, or ``'shipped:<name>'``.
    description : str
    """

    parameters: VehicleParameters
    defaulted: Tuple[str, ...]
    source: str
    description: str = ''

    @property
    def name(self) -> str:
        """The vehicle's name."""
        return self.parameters.name

    def defaulted_note(self) -> Optional[str]:
        """One line naming the fields taken from the thesis (``None`` when none)."""
        if not self.defaulted:
            return None
        return (f'vehicle {self.name!r}: {", ".join(self.defaulted)} not given, the thesis\'s '
                'Table 2-1 values are used')


def _shipped_dir():
    return resources.files('steer_model').joinpath('data/vehicles')


def vehicle_names() -> list:
    """Names of the shipped vehicles."""
    return sorted(entry.name[:-len('.yaml')] for entry in _shipped_dir().iterdir()
                  if entry.name.endswith('.yaml'))


def _number(key: str, value, where: str) -> float:
    if isinstance(value, str):
        # YAML 1.1 reads 1e8 (no dot) as text: take a number written that way
        try:
            value = float(value)
        except ValueError:
            pass
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise VehicleFileError(f'{where}: {key} must be a number [{_UNITS[key]}], got '
                               f'{value!r}')
    value = float(value)
    if not math.isfinite(value):
        raise VehicleFileError(f'{where}: {key} must be finite, got {value!r}')
    low, high = PLAUSIBLE_RANGES[key]
    if not low <= value <= high:
        raise VehicleFileError(
            f'{where}: {key} = {value:g} {_UNITS[key]} is not physical for a car (expected '
            f'{low:g} to {high:g} {_UNITS[key]}; a wrong unit?)')
    return value


def vehicle_from_mapping(data: Mapping, where: str = 'vehicle') -> VehicleFile:
    """Check a vehicle mapping (a parsed file) and make its :class:`VehicleFile`.

    Raises
    ------
    VehicleFileError
        Not a mapping, no or an empty ``name``, an unknown key, a value that is
        not a number or is outside :data:`PLAUSIBLE_RANGES`.
    """
    if not isinstance(data, Mapping):
        raise VehicleFileError(f'{where}: a vehicle file is a mapping of name and parameters, '
                               f'got {type(data).__name__}')
    unknown = [str(k) for k in data if k not in VEHICLE_FIELDS + _OTHER_KEYS]
    if unknown:
        raise VehicleFileError(f'{where}: unknown key(s) {", ".join(unknown)} (known: '
                               f'name, description, {", ".join(VEHICLE_FIELDS)})')
    name = data.get('name')
    if not isinstance(name, str) or not name.strip():
        raise VehicleFileError(f'{where}: the vehicle needs a name (a non-empty string)')
    description = data.get('description', '')
    if not isinstance(description, str):
        raise VehicleFileError(f'{where}: description must be text, got {description!r}')
    values = {key: _number(key, data[key], where) for key in VEHICLE_FIELDS if key in data}
    defaulted = tuple(key for key in VEHICLE_FIELDS if key not in data
                      and key != 'default_speed')
    speed = values.pop('default_speed', VehicleParameters.V_x)
    try:
        parameters = VehicleParameters(V_x=speed, name=name.strip(), **values)
    except ValueError as error:
        raise VehicleFileError(f'{where}: {error}') from None
    return VehicleFile(parameters, defaulted, where, description.strip())


def load_vehicle(source: Union[str, os.PathLike, VehicleParameters, None]) -> VehicleFile:
    """Load a vehicle: a shipped name, a YAML/JSON file, or parameters as they are.

    Parameters
    ----------
    source : str, path-like, VehicleParameters or None
        A name of :func:`vehicle_names`, a path to a vehicle file, or
        parameters (returned as a :class:`VehicleFile` with nothing
        defaulted); ``None`` or ``''``: the thesis's car.

    Raises
    ------
    VehicleFileError
        Unknown name, missing or unreadable file, not YAML, or a bad value.
    """
    if isinstance(source, VehicleParameters):
        return VehicleFile(source, (), 'parameters')
    if source is None or (isinstance(source, str) and not source.strip()):
        source = 'thesis-sedan'
    text_source = os.fspath(source)
    if not isinstance(text_source, str):
        raise VehicleFileError(f'a vehicle is a shipped name or a file path, got {source!r}')
    shipped = _shipped_dir().joinpath(f'{text_source}.yaml')
    looks_like_path = os.sep in text_source or text_source.endswith(('.yaml', '.yml', '.json'))
    if not looks_like_path and shipped.is_file():
        text = shipped.read_text()
        where = f'shipped:{text_source}'
    else:
        if not os.path.isfile(text_source):
            raise VehicleFileError(f'{text_source}: no such vehicle file, and not a shipped '
                                   f'vehicle ({", ".join(vehicle_names())})')
        try:
            with open(text_source, encoding='utf-8') as handle:
                text = handle.read(1 << 20)
        except (OSError, UnicodeDecodeError) as error:
            raise VehicleFileError(f'{text_source}: cannot read the vehicle file ({error})') \
                from None
        where = text_source
    import yaml
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise VehicleFileError(f'{where}: not a YAML or JSON file '
                               f'({str(error).splitlines()[0]})') from None
    return vehicle_from_mapping(data, where)


def vehicle_to_mapping(vehicle: VehicleParameters) -> dict:
    """Return the vehicle-file mapping of ``vehicle`` (``V_x`` as ``default_speed``)."""
    values = vehicle.numeric_dict()
    result = {'name': vehicle.label}
    for key in VEHICLE_FIELDS:
        result[key] = values['V_x' if key == 'default_speed' else key]
    return result


def vehicle_to_json(vehicle: VehicleParameters) -> str:
    """Compact JSON of :func:`vehicle_to_mapping` (for bag metadata and messages)."""
    return json.dumps(vehicle_to_mapping(vehicle), sort_keys=True, separators=(',', ':'))


def vehicle_from_json(text: str, where: str = 'vehicle') -> VehicleFile:
    """Inverse of :func:`vehicle_to_json` (checked like a file)."""
    try:
        data = json.loads(text)
    except (TypeError, ValueError) as error:
        raise VehicleFileError(f'{where}: not a vehicle JSON ({error})') from None
    return vehicle_from_mapping(data, where)


def understeer_gradient(vehicle: VehicleParameters) -> float:
    """Understeer gradient ``K_us`` [rad s^2/m] of the single-track model.

    ``K_us = m (l_r C_r - l_f C_f) / (2 C_f C_r L)`` (two tyres per axle):
    positive understeers (stable at every speed), zero is neutral (the
    thesis's car), negative oversteers and is unstable above the critical
    speed ``sqrt(-L / K_us)``.
    """
    v = vehicle
    return v.m * (v.l_r * v.C_alpha_r - v.l_f * v.C_alpha_f) / (
        2.0 * v.C_alpha_f * v.C_alpha_r * v.wheelbase)
