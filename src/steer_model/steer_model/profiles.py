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
    'driver_from_document',
    'driver_from_file',
    'read_driver_document',
    'DRIVER_FILE_SUFFIXES',
]

#: File names ``parse_driver`` reads as a profile file rather than a name.
DRIVER_FILE_SUFFIXES = ('.json', '.jsonl', '.yaml', '.yml')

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
    """Parse a ``--driver`` argument: a name, ``K_p=..,K_c=..,...`` values or a file.

    Explicit values with all seven names give a full-model driver, with the
    five simplified names a simplified one (or as ``model`` says).  A name
    ending in :data:`DRIVER_FILE_SUFFIXES` is read with :func:`driver_from_file`
    (a ``steer-fit --json`` result or a DriverProfile).
    """
    if text.strip().lower().endswith(DRIVER_FILE_SUFFIXES):
        return driver_from_file(text.strip())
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


def driver_from_document(document, source: str = '') -> DriverSpec:
    """Read a driver from a ``steer-fit --json`` document or a DriverProfile mapping.

    ``steer-fit``: ``model`` and ``parameters`` {name: value}.  DriverProfile
    (``ros2 topic echo`` YAML or the message's fields as JSON): ``model``,
    ``parameter_names`` and ``values``.  ``ValueError`` says what is wrong.
    """
    label = source or 'profile'
    if not isinstance(document, dict):
        raise ValueError(f'{label}: expected a JSON/YAML object, got {type(document).__name__}')
    if 'error' in document and 'parameters' not in document:
        raise ValueError(f'{label}: the fit failed: {document["error"]}')
    model = document.get('model')
    if isinstance(document.get('parameters'), dict):
        names, values = list(document['parameters']), list(document['parameters'].values())
    elif 'parameter_names' in document and 'values' in document:
        names, values = list(document['parameter_names']), list(document['values'])
    else:
        raise ValueError(f'{label}: neither a steer-fit result (model, parameters) nor a '
                         'DriverProfile (model, parameter_names, values)')
    if model not in ('full', 'simplified'):
        raise ValueError(f'{label}: model {model!r} is not a cybernetic driver model '
                         '(expected full or simplified)')
    given = {str(n): v for n, v in zip(names, values)}
    missing = [n for n in parameter_names(model) if n not in given]
    if missing:
        raise ValueError(f'{label}: the {model} model needs {", ".join(missing)}')
    try:
        chosen = {n: float(given[n]) for n in parameter_names(model)}
    except (TypeError, ValueError):
        raise ValueError(f'{label}: parameter values must be numbers') from None
    description = (f'{document.get("method", "")} fit of {document.get("input", "")}'.strip()
                   if 'parameters' in document else 'DriverProfile')
    return DriverSpec(source or 'file', model, chosen, description, False)


def driver_from_file(path: str) -> DriverSpec:
    """Read a driver file: steer-fit JSON (or its JSON Lines: the first), DriverProfile JSON/YAML.

    ``ValueError`` with the reason for a missing, empty or malformed file.
    """
    import os
    return driver_from_document(read_driver_document(path), os.path.basename(path))


def read_driver_document(path: str):
    """Return the document of a driver file (see :func:`driver_from_file`), unchecked.

    ``ValueError`` with the reason for a missing, empty or malformed file.
    """
    import json
    try:
        with open(path, encoding='utf-8') as handle:
            text = handle.read().strip()
    except OSError as error:
        raise ValueError(f'{path}: cannot read the driver file: {error.strerror}') from None
    if not text:
        raise ValueError(f'{path}: the driver file is empty')
    try:
        document = json.loads(text)
    except json.JSONDecodeError:
        try:
            document = json.loads(text.splitlines()[0])
        except json.JSONDecodeError:
            from ruamel.yaml import YAML
            from ruamel.yaml.error import YAMLError
            try:
                # ``ros2 topic echo`` separates messages with '---': the first one
                document = YAML(typ='safe').load(text.split('\n---')[0])
            except YAMLError as error:
                raise ValueError(f'{path}: neither JSON nor YAML '
                                 f'({str(error).splitlines()[0]})') from None
    return document
