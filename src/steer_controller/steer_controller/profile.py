"""Driver profiles for the controller: loaded from files or messages, checked for stability.

A profile is the cybernetic driver's parameters (``steer_model``; full model
``K_p, K_c, T_I, T_L, tau_p, K_r, K_t`` or the simplified model's five) plus
where they came from.  Sources:

* the JSON that ``steer-fit --json`` writes (``model``, ``parameters``; a batch
  run's JSON Lines: the first line);
* a ``steer_msgs/DriverProfile`` as YAML or JSON (what ``ros2 topic echo
  --once /driver_profile`` prints, or the message's fields): ``model``,
  ``parameter_names``, ``values``;
* explicit values or a named driver (``steer_model.profiles``).

:func:`check_profile` says why a profile must not steer: parameters outside
the model's domain, or a driver that does not keep the lane stably with the
vehicle (closed-loop eigenvalues).
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Dict, Mapping, Optional

import numpy as np
from steer_model.parameters import VehicleParameters, parameter_names, validate_driver_parameters
from steer_model.profiles import DRIVER_FILE_SUFFIXES, driver_from_document, parse_driver, \
    read_driver_document
from steer_model.stability import max_real_eigenvalue

__all__ = [
    'Profile',
    'ProfileError',
    'check_profile',
    'load_profile',
    'profile_from_document',
    'profile_from_message',
    'profile_from_text',
]


class ProfileError(ValueError):
    """A profile that cannot be used, with the reason."""


@dataclasses.dataclass(frozen=True)
class Profile:
    """A driver's parameters for the controller.

    Attributes
    ----------
    model : {'full', 'simplified'}
    parameters : dict
        Values by name (:func:`steer_model.parameters.parameter_names`), SI.
    source : str
        Where it came from (a path, ``driver_profile``, a driver name).
    stamp : float or None
        Time [s] the profile refers to (a message's ``header.stamp``), for the
        staleness test; ``None`` for a fixed profile (never stale).
    """

    model: str
    parameters: Dict[str, float]
    source: str = ''
    stamp: Optional[float] = None

    def vector(self) -> np.ndarray:
        """Parameters in the model's order."""
        return np.array([self.parameters[n] for n in parameter_names(self.model)])

    def _replace_stamp(self, stamp: Optional[float]) -> 'Profile':
        return dataclasses.replace(self, stamp=stamp)


def _from_spec(spec, source: str, stamp=None) -> Profile:
    return Profile(spec.model, dict(spec.values), source, stamp)


def profile_from_document(document: Mapping, source: str = '') -> Profile:
    """Read a ``steer-fit --json`` document or a DriverProfile as a mapping.

    A fit the estimator refused as a profile (a non-empty ``refusal``: not
    determined, far from white, not closed-loop stable) raises
    :class:`ProfileError`: its numbers would not steer like the driver.
    """
    refusal = document.get('refusal') if isinstance(document, Mapping) else None
    if refusal:
        raise ProfileError(f'{source or "profile"}: the estimator refused this fit as a '
                           f'profile: {refusal}')
    try:
        spec = driver_from_document(dict(document) if isinstance(document, Mapping)
                                    else document, source)
    except ValueError as error:
        raise ProfileError(str(error)) from None
    stamp = None
    header = document.get('header') if isinstance(document, Mapping) else None
    if isinstance(header, Mapping) and isinstance(header.get('stamp'), Mapping):
        stamp = float(header['stamp'].get('sec', 0)) + 1e-9 * float(
            header['stamp'].get('nanosec', 0))
    return _from_spec(spec, source, stamp)


def load_profile(path: str) -> Profile:
    """Load a profile file: steer-fit JSON (or JSON Lines), DriverProfile JSON or YAML.

    A fit the estimator refused as a profile raises :class:`ProfileError`
    (see :func:`profile_from_document`).
    """
    try:
        document = read_driver_document(path)
    except ValueError as error:
        raise ProfileError(str(error)) from None
    return profile_from_document(document, os.path.basename(path))


def profile_from_message(msg, source: str = 'driver_profile') -> Profile:
    """Read a ``steer_msgs/DriverProfile`` message (``header.stamp`` is the profile's time)."""
    stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
    return profile_from_document({'model': msg.model, 'parameter_names': list(msg.parameter_names),
                                  'values': list(msg.values)}, source)._replace_stamp(stamp)


def profile_from_text(text: str) -> Profile:
    """Read a driver name, explicit values ``K_p=..,K_c=..,...`` or a profile file."""
    if text.strip().lower().endswith(DRIVER_FILE_SUFFIXES):
        return load_profile(text.strip())
    try:
        spec = parse_driver(text)
    except ValueError as error:
        raise ProfileError(str(error)) from None
    return _from_spec(spec, text)


def check_profile(profile: Profile, vehicle: Optional[VehicleParameters] = None,
                  margin: float = 0.0) -> Optional[str]:
    """Why ``profile`` must not steer, or ``None``.

    Parameters
    ----------
    profile : Profile
    vehicle : VehicleParameters, optional
    margin : float
        Required stability margin [1/s]: the slowest closed-loop pole's real
        part must be below ``-margin``.
    """
    values = profile.vector()
    if not np.all(np.isfinite(values)):
        return 'the profile has non-finite parameters'
    try:
        validate_driver_parameters(values[None, :], parameter_names(profile.model))
    except ValueError as error:
        return str(error)
    worst = float(max_real_eigenvalue(values, vehicle, profile.model, 'closed'))
    if not math.isfinite(worst) or worst >= -margin:
        return (f'the driver does not keep the lane stably with this vehicle (slowest '
                f'closed-loop pole {worst:+.3f} 1/s, margin {margin:g} 1/s)')
    return None
