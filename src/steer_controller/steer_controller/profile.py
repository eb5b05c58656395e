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
the model's domain, a driver that does not keep the lane stably with the
vehicle (closed-loop eigenvalues), or, in shared control, a driver and the
assist that together do not (the driver's torque and ``authority`` times a copy
of it, at every authority a fade passes through), or a loop so lightly damped
that it would amplify the driver's remnant (``min_damping``).
:func:`check_assist` says why a profile must not assist a driver who is
estimated to be someone else (the controller keeps its last good profile
when a new one is refused; the new one is then the best estimate of the
driver it assists).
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
from steer_model.stability import (assisted_loop_eigenvalues, damping_ratios, min_damping_ratio,
                                   shared_loop_eigenvalues)

__all__ = [
    'Profile',
    'ProfileError',
    'check_profile',
    'check_assist',
    'load_profile',
    'profile_from_document',
    'profile_from_message',
    'profile_from_text',
    'shared_authority_limit',
]

#: The cybernetic driver models a profile can be of (``steer_model.parameters``).
MODELS = ('full', 'simplified')
#: Largest step between the authorities at which the shared loop is checked [-].
AUTHORITY_STEP = 0.05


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
    reference_speed : float or None
        Speed [m/s] the profile was identified at (its combinations' speed);
        ``None`` when unknown.
    speed_independent : bool
        K_p, K_c and K_r are each determined (a drive whose speed changed), so
        the profile steers like the driver at any speed; otherwise only their
        combinations at ``reference_speed`` are known (a constant speed) and
        the controller keeps to a band around it.
    """

    model: str
    parameters: Dict[str, float]
    source: str = ''
    stamp: Optional[float] = None
    reference_speed: Optional[float] = None
    speed_independent: bool = False

    def vector(self) -> np.ndarray:
        """Parameters in the model's order."""
        return np.array([self.parameters[n] for n in parameter_names(self.model)])

    def _replace_stamp(self, stamp: Optional[float]) -> 'Profile':
        return dataclasses.replace(self, stamp=stamp)


def _from_spec(spec, source: str, stamp=None, reference_speed=None,
               speed_independent=None) -> Profile:
    if spec.model not in MODELS:
        # the simulator's other driver family (Salvucci & Gray): not a cybernetic profile
        raise ProfileError(f'{source or "profile"}: {spec.model!r} is not a cybernetic driver '
                           f'profile (models {", ".join(MODELS)}); fit one to a drive of this '
                           f'driver with steer-fit and use its JSON')
    if speed_independent is None:
        # a named or explicit driver is its own model: the same driver at every speed
        speed_independent = spec.model == 'full'
    return Profile(spec.model, dict(spec.values), source, stamp, reference_speed,
                   bool(speed_independent))


def _speed_information(document: Mapping):
    """``(reference_speed, speed_independent)`` of a fit's or a DriverProfile's document."""
    speed = document.get('reference_speed')
    try:
        speed = float(speed) if speed else None
    except (TypeError, ValueError):
        speed = None
    if speed is not None and not (math.isfinite(speed) and speed > 0):
        speed = None
    determined = document.get('determined')
    names = document.get('parameter_names')
    if isinstance(determined, Mapping):
        flags = {str(k): bool(v) for k, v in determined.items()}
    elif isinstance(determined, (list, tuple)) and isinstance(names, (list, tuple)) and \
            len(determined) == len(names):
        flags = {str(n): bool(v) for n, v in zip(names, determined)}
    else:
        flags = {}
    independent = document.get('model') == 'full' and all(
        flags.get(n, False) for n in ('K_p', 'K_c', 'K_r', 'K_t'))
    return speed, independent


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
    speed, independent = _speed_information(document) if isinstance(document, Mapping) \
        else (None, False)
    return _from_spec(spec, source, stamp, speed, independent)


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
    document = {'model': msg.model, 'parameter_names': list(msg.parameter_names),
                'values': list(msg.values),
                'reference_speed': float(getattr(msg, 'reference_speed', 0.0)),
                'determined': list(getattr(msg, 'determined', []))}
    return profile_from_document(document, source)._replace_stamp(stamp)


def profile_from_text(text: str) -> Profile:
    """Read a driver name, explicit values ``K_p=..,K_c=..,...`` or a profile file."""
    if text.strip().lower().endswith(DRIVER_FILE_SUFFIXES):
        return load_profile(text.strip())
    try:
        spec = parse_driver(text)
    except ValueError as error:
        raise ProfileError(str(error)) from None
    return _from_spec(spec, text)


def _authority_grid(authority: float) -> np.ndarray:
    """Return authorities from 0 to ``authority``, at most :data:`AUTHORITY_STEP` apart."""
    steps = max(1, int(math.ceil(authority / AUTHORITY_STEP - 1e-9)))
    return np.linspace(0.0, authority, steps + 1)


def _loop_margins(profile: Profile, vehicle: Optional[VehicleParameters],
                  authorities: np.ndarray):
    """Return the shared loop's poles, slowest real part and smallest damping per authority."""
    poles = shared_loop_eigenvalues(profile.vector(), vehicle, profile.model, authorities)
    return poles, poles.real.max(axis=-1), min_damping_ratio(poles)


def _acceptable(worst: np.ndarray, damping: np.ndarray, margin: float,
                min_damping: float) -> np.ndarray:
    return np.isfinite(worst) & (worst < -margin) & np.isfinite(damping) & \
        (damping >= min_damping)


def shared_authority_limit(profile: Profile, vehicle: Optional[VehicleParameters] = None,
                           margin: float = 0.0, min_damping: float = 0.0,
                           upper: float = 1.0) -> float:
    """Return the largest authority up to which shared control is stable and damped.

    A multiple of :data:`AUTHORITY_STEP`: every authority from 0 up to the
    returned one keeps the shared loop
    (:func:`steer_model.stability.shared_loop_eigenvalues`) with its slowest
    pole below ``-margin`` [1/s] and every mode's damping ratio at least
    ``min_damping``; 0 when not even the driver alone does.  ``nan`` for
    parameters outside the model's domain.
    """
    try:
        grid = _authority_grid(upper)
        _, worst, damping = _loop_margins(profile, vehicle, grid)
    except ValueError:
        return math.nan
    return _limit(grid, _acceptable(worst, damping, margin, min_damping))


def _limit(grid: np.ndarray, good: np.ndarray) -> float:
    """Return the last authority of ``grid`` before the first one that is not ``good``."""
    if good.all():
        return float(grid[-1])
    first_bad = int(np.argmin(good))
    return round(float(grid[first_bad - 1]), 9) if first_bad > 0 else 0.0


def _mode(poles: np.ndarray, worst_damped: bool) -> str:
    """Describe the slowest (or the least damped) mode of a set of poles."""
    ratio = damping_ratios(poles)
    k = int(np.argmin(ratio)) if worst_damped else int(np.argmax(poles.real))
    frequency = abs(poles[k].imag) / (2 * math.pi)
    return (f'pole {poles[k].real:+.3f}{poles[k].imag:+.2f}j 1/s, damping ratio {ratio[k]:.3f}'
            f'{f" at {frequency:.2f} Hz" if frequency > 0 else ""}')


def check_profile(profile: Profile, vehicle: Optional[VehicleParameters] = None,
                  margin: float = 0.0, authority: float = 0.0,
                  min_damping: float = 0.0) -> Optional[str]:
    """Why ``profile`` must not steer, or ``None``.

    Parameters
    ----------
    profile : Profile
    vehicle : VehicleParameters, optional
    margin : float
        Required stability margin [1/s]: the slowest closed-loop pole's real
        part must be below ``-margin``.
    authority : float
        Shared control: the assist adds ``authority`` times the profile's
        torque to the driver's own.  The loop of a driver like the profile
        plus that assist is checked at every authority from 0 (a fade
        starting; the driver alone) to ``authority``.  0: the profile steers
        alone (automated mode, or the driver alone).
    min_damping : float
        Smallest damping ratio allowed of any mode of the loop [-].  A
        lightly damped loop amplifies the driver's remnant: measured in the
        simulator, a loop at damping 0.04 carries 1.3 to 1.8 times the
        driver's own steering torque, at 0.02 four to eleven times.
    """
    if profile.model not in MODELS:
        return f'unknown model {profile.model!r}: expected {" or ".join(MODELS)}'
    try:
        values = profile.vector()
    except KeyError as error:
        return f'the profile has no value for {error.args[0]}'
    if not np.all(np.isfinite(values)):
        names = [n for n, v in zip(parameter_names(profile.model), values) if not np.isfinite(v)]
        return f'the profile has non-finite parameters: {", ".join(names)}'
    try:
        validate_driver_parameters(values[None, :], parameter_names(profile.model))
    except ValueError as error:
        return str(error)
    grid = _authority_grid(float(authority)) if authority > 0 else np.zeros(1)
    poles, worst, damping = _loop_margins(profile, vehicle, grid)
    if not (np.isfinite(worst[0]) and worst[0] < -margin):
        return (f'the driver does not keep the lane stably with this vehicle (slowest '
                f'closed-loop pole {worst[0]:+.3f} 1/s, margin {margin:g} 1/s)')
    if not damping[0] >= min_damping:
        return (f'the driver\'s loop with this vehicle is lightly damped ({_mode(poles[0], True)}'
                f'; at least {min_damping:g} required)')
    good = _acceptable(worst, damping, margin, min_damping)
    if good.all():
        return None
    unstable, where = _first_failure(grid, poles, worst, good, margin, min_damping)
    what = ('do not keep the lane stably' if unstable else
            'are lightly damped, amplifying the driver\'s remnant')
    limit = _limit(grid, good)           # the same grid as shared_authority_limit's
    return (f'in shared control at authority {authority:g} the driver and the assist together '
            f'{what} ({where}); with this profile shared control is acceptable up to authority '
            f'{limit:.3g}')


def _first_failure(grid, poles, worst, good, margin: float, min_damping: float):
    """Describe the first authority of ``grid`` that is not ``good``.

    Returns whether the loop is unstable there (else lightly damped) and the
    mode, the authority and the requirement it misses, for a message.
    """
    first = int(np.argmin(good))
    unstable = not (np.isfinite(worst[first]) and worst[first] < -margin)
    demand = (f'margin {margin:g} 1/s' if unstable else f'damping ratio at least {min_damping:g}')
    return unstable, (f'{_mode(poles[first], not unstable)} at authority {grid[first]:.3g}, '
                      f'{demand}')


def _describe(profile: Profile) -> str:
    """Name a profile for a message: its source and, when stamped, its time."""
    name = profile.source or 'a profile'
    return name if profile.stamp is None else f'{name} of {profile.stamp:.2f} s'


def check_assist(human: Profile, assist: Profile, vehicle: Optional[VehicleParameters] = None,
                 margin: float = 0.0, authority: float = 0.0,
                 min_damping: float = 0.0) -> Optional[str]:
    """Why ``assist`` must not assist the driver ``human`` in shared control, or ``None``.

    The loop of the driver ``human`` plus ``authority`` times the torque of
    another profile, ``assist``
    (:func:`steer_model.stability.assisted_loop_eigenvalues`), is checked at
    every authority from 0 to ``authority`` (a fade passes through them all)
    for the slowest pole below ``-margin`` [1/s] and every damping ratio at
    least ``min_damping``.  When the driver alone (authority 0) already
    fails, the assist is not what makes the loop fail: ``None``
    (:func:`check_profile` of ``human`` says why).  ``None`` also for
    ``authority`` 0 (no assist) and for profiles :func:`check_profile`
    refuses as such (nothing can be said of their loop).

    Parameters
    ----------
    human : Profile
        The best estimate of the driver steering now.
    assist : Profile
        The profile whose torque the assist applies.
    vehicle : VehicleParameters, optional
    margin, authority, min_damping : float
        As :func:`check_profile`.
    """
    if not authority > 0:
        return None
    # either profile refused as such, or the driver failing alone: not the pair's doing
    if check_profile(human, vehicle, margin, 0.0, min_damping) is not None or \
            check_profile(assist, vehicle, margin) is not None:
        return None
    grid = _authority_grid(float(authority))
    poles = assisted_loop_eigenvalues(human.vector(), assist.vector(), vehicle, human.model,
                                      assist.model, grid)
    worst, damping = poles.real.max(axis=-1), min_damping_ratio(poles)
    good = _acceptable(worst, damping, margin, min_damping)
    if not good[0] or good.all():
        # (at authority 0 the assist's states drive nothing: nothing to blame it for)
        return None
    unstable, where = _first_failure(grid, poles, worst, good, margin, min_damping)
    what = ('does not keep the lane stably' if unstable else
            'is lightly damped, amplifying the driver\'s remnant')
    return (f'the driver now estimated ({_describe(human)}) with the assist of '
            f'{_describe(assist)} at authority {authority:g} {what} ({where}); '
            f'together they are acceptable up to authority {_limit(grid, good):.3g}')
