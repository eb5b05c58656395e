"""The individualized human-like steering controller, ROS-free.

A driver profile turned into steering torque: the cybernetic driver of
``steer_model`` (the driver alone, ``structure='driver_only'``: inputs road
curvature, near-point angle, steering-wheel angle; output the driver's torque)
run as a controller, with the near-point angle from the same vehicle observer
the closed-loop estimator uses (:class:`steer_model.observer.VehicleObserver`,
its causal Kalman filter, one sample at a time).

One call of :meth:`HumanLikeController.step` per sample: the measured
curvature, lateral error and wheel angle in, the assist torque out.

Modes (:attr:`ControllerSettings.mode`):

* ``automated`` -- the controller steers alone (the human's hands off): the
  assist is the controller's torque;
* ``shared`` -- haptic shared control: the assist is ``authority`` times the
  controller's torque, the human keeps steering (``authority`` 0 .. 1).

Safety, in the order applied to every sample:

1. *Bad input never reaches the output*: a non-finite sample is not fed to
   the models (counted) and the assist fades; time going backwards by more
   than ``input_timeout_s``, or a gap longer than it, resets the observer and
   the driver model (a new run) and the assist fades in again from zero.
   The models step once per sample period ``dt``: samples go onto a grid of
   ``dt`` from the first sample of a run, and one of a step already stepped
   -- a duplicate, one delivered out of order, one of a burst faster than
   the rate -- is not stepped (counted ``skipped``; the assist is held);
   the models step through missing samples (a non-finite one, a silence
   shorter than ``input_timeout_s``) with the inputs interpolated
   (``interpolated``), so that they keep time with the vehicle.
2. *Only stable profiles steer*: a profile whose driver does not keep the
   lane stably with the vehicle is refused and the last good one kept
   (:func:`steer_controller.profile.check_profile`).  In shared mode the
   loop of a driver like the profile plus the assist (the column feels
   ``1 + authority`` times the driver's torque) must be stable too, at every
   authority from 0 up; and every mode damped to at least ``min_damping``
   (a lightly damped loop amplifies the driver's remnant).  A change of mode
   or authority that would break this is refused
   (:meth:`HumanLikeController.reconfigure`).
   A refused profile is still the best estimate of the driver steering now:
   in shared mode, when the loop of *that* driver with the assist of the
   profile kept is unstable or lightly damped at some authority up to
   ``authority`` (:func:`steer_controller.profile.check_assist`), the assist
   fades to zero (counted ``mismatch_fades``) until a profile is accepted,
   or a newer estimate, or a change of the settings, makes the pair
   acceptable again.
3. *Profile changes are blended*, never stepped: the new profile's model
   runs beside the old one and the torque crossfades over ``blend_s``.
4. *Stale profile or stale input fades the assist to zero* (over ``fade_s``):
   a profile older than ``profile_timeout_s`` (0: never stale), no profile
   at all, or a sample more than ``input_timeout_s`` after the previous one.
5. *Torque and torque-rate limits*: ``|assist| <= max_torque``,
   ``|d assist / dt| <= max_torque_rate``.

The speed.  Given the measured speed (:meth:`HumanLikeController.step`'s
``speed``), the observer and the driver model are evaluated at it sample by
sample (frozen-speed LPV, :mod:`steer_model.lpv`; without it at the vehicle's
``V_x``).  A profile that determines K_p, K_c and K_r each (identified on a
drive whose speed changed: :attr:`~steer_controller.profile.Profile.speed_independent`)
steers like its driver at any speed; one that holds only the combinations of
one speed (G K_p, G K_c with G = K_r V + K_t at its ``reference_speed``) is not
the driver at another speed, so the assist fades outside ``speed_band``
around that speed (and fades in again inside it), and the reason says so.  A
profile is checked for stability at the speed it steers at (at the band's
edges and the reference speed, or over ``check_speeds`` when it holds at
every speed); at a speed where it does not keep the lane stably the assist
fades.  The vehicle sensors (yaw rate, heading error, lateral acceleration)
go to the observer when given.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Dict, List, Optional

import numpy as np
import collections

from steer_model.lpv import speed_basis
from steer_model.observer import SPEED_QUANTUM, ObserverSettings, VehicleObserver
from steer_model.parameters import VehicleParameters
from steer_model.simulate import discretize
from steer_model.statespace import build_system

from .profile import Profile, check_assist, check_profile, shared_authority_limit

__all__ = [
    'MODES',
    'ControllerSettings',
    'ControllerOutput',
    'DriverModel',
    'HumanLikeController',
]

#: Values of :attr:`ControllerSettings.mode`.
MODES = ('automated', 'shared')


@dataclasses.dataclass(frozen=True)
class ControllerSettings:
    """Settings of :class:`HumanLikeController` (SI).

    Attributes
    ----------
    mode : {'automated', 'shared'}
    authority : float
        Shared mode: share of the controller's torque applied, 0 .. 1.
    blend_s : float
        Crossfade of a profile change [s] (0: switch at once).
    max_torque : float
        Largest assist torque [N m].
    max_torque_rate : float
        Largest rate of change of the assist [N m/s].
    profile_timeout_s : float
        A profile older than this (its stamp against the sample time) is
        stale [s]; 0: profiles never go stale.
    input_timeout_s : float
        A sample more than this after the previous one is a gap [s]: the
        controller restarts and the assist fades in again.
    fade_s : float
        Time of a fade of the assist to zero or back [s].
    stability_margin : float
        A profile must keep the lane with its slowest closed-loop pole below
        ``-stability_margin`` [1/s].
    min_damping : float
        Every mode of the loop (the profile alone; in shared mode the driver
        and the assist together, at every authority up to ``authority``) must
        have at least this damping ratio [-].  The default 0.04 keeps the
        simulator's drivers' steering torque within about 1.8 times their own
        (remnant 0.2 N m); at 0.02 it grows four- to elevenfold.
    dt : float
        Sample time [s].
    vehicle : VehicleParameters
        The car; its ``V_x`` is the speed when none is measured.
    observer : ObserverSettings or None
    speed_band : float
        A profile that holds at one speed only assists within this relative
        band around it (0.15: 17 to 23 m/s for a profile of 20 m/s) [-].
    """

    mode: str = 'shared'
    authority: float = 0.5
    blend_s: float = 2.0
    max_torque: float = 5.0
    max_torque_rate: float = 50.0
    profile_timeout_s: float = 0.0
    input_timeout_s: float = 0.2
    fade_s: float = 0.5
    stability_margin: float = 0.0
    min_damping: float = 0.04
    dt: float = 0.01
    vehicle: VehicleParameters = dataclasses.field(default_factory=VehicleParameters)
    observer: Optional[ObserverSettings] = None
    speed_band: float = 0.15

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f'unknown mode {self.mode!r}: expected automated or shared')
        checks = (('authority', 0.0, 1.0), ('blend_s', 0.0, None), ('max_torque', 0.0, None),
                  ('max_torque_rate', 0.0, None), ('profile_timeout_s', 0.0, None),
                  ('input_timeout_s', 0.0, None), ('fade_s', 0.0, None),
                  ('stability_margin', 0.0, None), ('min_damping', 0.0, 1.0),
                  ('dt', 0.0, None), ('speed_band', 0.0, 1.0))
        for name, lower, upper in checks:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise ValueError(f'{name} must be a finite number, got {value!r}')
            if value < lower or (upper is not None and value > upper):
                bound = f'in [{lower:g}, {upper:g}]' if upper is not None else f'>= {lower:g}'
                raise ValueError(f'{name} must be {bound}, got {value!r}')
        for name in ('max_torque', 'max_torque_rate', 'input_timeout_s', 'dt'):
            if not getattr(self, name) > 0:
                raise ValueError(f'{name} must be positive, got {getattr(self, name)!r}')

    @property
    def gain(self) -> float:
        """Share of the controller's torque the assist applies (1 automated)."""
        return 1.0 if self.mode == 'automated' else float(self.authority)

    @property
    def shared_authority(self) -> float:
        """Authority at which the shared loop is checked (0 in automated mode: no human torque)."""
        return float(self.authority) if self.mode == 'shared' else 0.0

    def replace(self, **changes) -> 'ControllerSettings':
        """Return a copy with some settings changed (validated)."""
        return dataclasses.replace(self, **changes)


@dataclasses.dataclass(frozen=True)
class ControllerOutput:
    """One sample of the controller.

    Attributes
    ----------
    assist_torque : float
        Torque to apply to the steering column [N m] (mode, fades and limits
        applied; always finite).
    driver_torque : float
        The profile's torque for this sample before mode, fades and limits
        [N m] (``nan`` when no model ran).
    gain : float
        The fade factor applied, 0 .. 1.
    blending : bool
        A profile change is being crossfaded.
    limited : bool
        The torque or the rate limit cut the assist.
    reason : str
        Why the assist is faded ('' when it is not).
    """

    assist_torque: float
    driver_torque: float
    gain: float
    blending: bool
    limited: bool
    reason: str


class DriverModel:
    """The driver alone of one profile, stepped with a first-order hold.

    Parameters
    ----------
    profile : Profile
    settings : ControllerSettings
    """

    def __init__(self, profile: Profile, settings: ControllerSettings):
        self.profile = profile
        self._settings = settings
        system = build_system(profile.parameters, settings.vehicle, profile.model,
                              'driver_only')
        discrete = discretize(system, settings.dt, 'foh')
        self._A, self._B, self._B_next = discrete.A, discrete.B, discrete.B_next
        self._C = discrete.C[0]
        self._basis = None
        self._speed_models: 'collections.OrderedDict' = collections.OrderedDict()
        self._x: Optional[np.ndarray] = None
        self._u: Optional[np.ndarray] = None
        self._speed: Optional[float] = None

    def reset(self) -> None:
        """Forget the state: the next sample starts from its steady state."""
        self._x = None
        self._u = None
        self._speed = None

    def _matrices(self, speed: Optional[float]):
        """Discrete matrices at an interval speed (the vehicle's when ``None``)."""
        if speed is None or speed == self._settings.vehicle.V_x:
            return self._A, self._B, self._B_next
        key = float(np.round(speed / SPEED_QUANTUM) * SPEED_QUANTUM)
        cached = self._speed_models.get(key)
        if cached is None:
            if self._basis is None:
                self._basis = speed_basis(lambda v: build_system(
                    self.profile.parameters, v, self.profile.model, 'driver_only'),
                    self._settings.vehicle)
            discrete = discretize(self._basis.system([key]).select(0), self._settings.dt,
                                  'foh')
            cached = (discrete.A, discrete.B, discrete.B_next)
            self._speed_models[key] = cached
            while len(self._speed_models) > 256:
                self._speed_models.popitem(last=False)
        else:
            self._speed_models.move_to_end(key)
        return cached

    def step(self, u: np.ndarray, speed: Optional[float] = None) -> float:
        """Take the inputs of a sample (curvature, near angle, wheel angle); return the torque.

        ``speed`` [m/s]: the model over the interval from the last sample is the
        driver's at the interval's mean speed (frozen-speed LPV, speeds to
        :data:`steer_model.observer.SPEED_QUANTUM`); ``None``: the vehicle's.
        The first sample after a reset puts the model in its steady state for
        those inputs (no start-up transient).
        """
        u = np.asarray(u, dtype=float)
        if self._x is None:
            A, B, B_next = self._matrices(speed)
            n = A.shape[0]
            self._x = np.linalg.solve(np.eye(n) - A, (B + B_next) @ u)
        else:
            interval = speed if speed is None or self._speed is None or speed == self._speed \
                else 0.5 * (speed + self._speed)
            A, B, B_next = self._matrices(interval)
            self._x = A @ self._x + B @ self._u + B_next @ u
        self._u = u
        self._speed = speed
        return float(self._C @ self._x)


def _check(profile: Profile, settings: ControllerSettings,
           speed: Optional[float] = None) -> Optional[str]:
    """:func:`check_profile` of ``profile`` under ``settings`` (shared loop in shared mode).

    At ``speed`` [m/s] (default the vehicle's ``V_x``).
    """
    vehicle = settings.vehicle if speed is None else settings.vehicle.replace(V_x=speed)
    return check_profile(profile, vehicle, settings.stability_margin,
                         settings.shared_authority, settings.min_damping)


#: Speeds [m/s] at which a profile is checked when the car's speed is measured: it must
#: keep the lane at the speed it steers at (checks cached per this many m/s).
CHECK_SPEED_STEP = 0.5


def _band(profile: Profile, settings: ControllerSettings):
    """``(low, high)`` speeds [m/s] a profile of one speed assists in (``None``: any)."""
    if profile.speed_independent or profile.reference_speed is None:
        return None
    width = settings.speed_band * profile.reference_speed
    return profile.reference_speed - width, profile.reference_speed + width


class HumanLikeController:
    """The controller of the module docstring.

    Parameters
    ----------
    settings : ControllerSettings, optional
    profile : Profile, optional
        Start with this profile (refused with ``ValueError`` if unstable).
    """

    def __init__(self, settings: Optional[ControllerSettings] = None,
                 profile: Optional[Profile] = None):
        self.settings = settings or ControllerSettings()
        self._observer = VehicleObserver(self.settings.vehicle, self.settings.dt,
                                         self.settings.observer)
        self._model: Optional[DriverModel] = None
        self._previous: Optional[DriverModel] = None
        self._blend = 1.0
        self._gain = 0.0
        self._assist = 0.0
        self._last_t: Optional[float] = None
        self._origin_t = 0.0          # time of the first sample of the run [s]
        self._last_step = 0           # grid step of the last stepped sample
        self._last_inputs = (0.0, 0.0, 0.0)
        self.counters: Dict[str, int] = {
            'samples': 0, 'nonfinite': 0, 'time_jumps': 0, 'gaps': 0, 'skipped': 0,
            'interpolated': 0,
            'profiles_accepted': 0, 'profiles_refused': 0, 'limited': 0, 'mismatch_fades': 0,
            'speed_fades': 0}
        self.last_refusal = ''
        self._estimate: Optional[Profile] = None   # the newest profile offered
        self.mismatch = ''
        self._limit_cache = None
        self._speed_checks: Dict[tuple, Optional[str]] = {}
        self.speed_reason = ''
        if profile is not None:
            reason = self.set_profile(profile)
            if reason is not None:
                raise ValueError(reason)

    # ------------------------------------------------------------------ profiles
    @property
    def profile(self) -> Optional[Profile]:
        """The profile steering now (the new one during a blend)."""
        return None if self._model is None else self._model.profile

    @property
    def authority_limit(self) -> float:
        """Largest authority up to which shared control with this profile is acceptable.

        Stable and damped (``stability_margin``, ``min_damping``), a multiple
        of 0.05 (:func:`steer_controller.profile.shared_authority_limit`);
        ``nan`` without a profile.
        """
        profile = self.profile
        if profile is None:
            return math.nan
        key = (self.settings.vehicle, self.settings.stability_margin, self.settings.min_damping)
        cache = self._limit_cache
        if cache is None or cache[0] is not profile or cache[1] != key:
            limit = shared_authority_limit(profile, self.settings.vehicle,
                                           self.settings.stability_margin,
                                           self.settings.min_damping)
            self._limit_cache = cache = (profile, key, limit)
        return cache[2]

    def set_profile(self, profile: Profile) -> Optional[str]:
        """Take a new profile; return why it is refused (``None``: accepted).

        A refused profile leaves the controller as it was (the last good
        profile keeps steering).  An accepted one is crossfaded in over
        ``blend_s`` (at once when there was none).
        """
        self._estimate = profile
        reason = _check(profile, self.settings)
        if reason is not None:
            self.counters['profiles_refused'] += 1
            self.last_refusal = reason
            self._update_mismatch()
            return reason
        model = DriverModel(profile, self.settings)
        if self._model is not None and self.settings.blend_s > 0:
            self._previous, self._blend = self._model, 0.0
        else:
            self._previous, self._blend = None, 1.0
        self._model = model
        self.counters['profiles_accepted'] += 1
        self._update_mismatch()
        return None

    def _update_mismatch(self) -> None:
        """Check the profile steering against the newest estimate of the driver.

        Sets :attr:`mismatch`: why the assist is faded ('' when it is not).
        """
        s = self.settings
        reason = None
        if self._model is not None and self._estimate is not None and \
                self._estimate is not self._model.profile and s.mode == 'shared':
            reason = check_assist(self._estimate, self._model.profile, s.vehicle,
                                  s.stability_margin, s.shared_authority, s.min_damping)
        if reason and not self.mismatch:
            self.counters['mismatch_fades'] += 1
        self.mismatch = reason or ''

    def reconfigure(self, settings: ControllerSettings,
                    profile: Optional[Profile] = None) -> Optional[str]:
        """Change the settings (mode, authority, limits, timeouts) from the next sample.

        Parameters
        ----------
        settings : ControllerSettings
        profile : Profile, optional
            Take this profile with the new settings (as :meth:`set_profile`).

        Returns
        -------
        str or None
            Why the change is refused (``None``: applied).  The profile that
            would steer (``profile``, else the current one) is checked under
            the new settings: a mode or authority at which the driver and the
            assist together are unstable is refused, and nothing changes.

        A change of the vehicle, the sample time or the observer restarts the
        observer and the driver models.
        """
        candidate = profile if profile is not None else self.profile
        if candidate is not None:
            reason = _check(candidate, settings)
            if reason is not None:
                if profile is not None:
                    self.counters['profiles_refused'] += 1
                self.last_refusal = reason
                return reason
        structural = (settings.vehicle != self.settings.vehicle or settings.dt != self.settings.dt
                      or settings.observer != self.settings.observer)
        self.settings = settings
        if structural:
            self._observer = VehicleObserver(settings.vehicle, settings.dt, settings.observer)
            if self._model is not None:
                self._model = DriverModel(self._model.profile, settings)
            self._previous = None
            self._blend = 1.0
            self._restart()
        if profile is not None:
            return self.set_profile(profile)
        self._update_mismatch()
        return None

    # ------------------------------------------------------------------ stepping
    def _restart(self) -> None:
        self._observer.reset()
        for model in (self._model, self._previous):
            if model is not None:
                model.reset()

    def _fade_towards(self, target: float) -> None:
        s = self.settings
        step = 1.0 if s.fade_s == 0 else s.dt / s.fade_s
        self._gain = min(target, self._gain + step) if target > self._gain else \
            max(target, self._gain - step)

    def _limit(self, target: float) -> (float, bool):
        s = self.settings
        limited = False
        value = target
        if abs(value) > s.max_torque:
            value = math.copysign(s.max_torque, value)
            limited = True
        most = s.max_torque_rate * s.dt
        if abs(value - self._assist) > most:
            value = self._assist + math.copysign(most, value - self._assist)
            limited = True
        return value, limited

    def _advance(self, curvature: float, lateral_error: float, wheel_angle: float,
                 speed: Optional[float] = None, sensors: Optional[dict] = None) -> float:
        """Step the observer and the driver model(s) by one sample; return the torque [N m]."""
        s = self.settings
        state = self._observer.update(wheel_angle, curvature, lateral_error, speed,
                                      **(sensors or {}))
        u = np.array([curvature, self._observer.near_angle(state), wheel_angle])
        if self._model is None:
            return math.nan
        torque = self._model.step(u, speed)
        if self._previous is not None:
            old = self._previous.step(u, speed)
            self._blend = min(1.0, self._blend + s.dt / s.blend_s)
            torque = self._blend * torque + (1.0 - self._blend) * old
            if self._blend >= 1.0:
                self._previous = None
        return torque

    def _speed_fade(self, speed: Optional[float]) -> str:
        """Why the profile must not assist at the measured ``speed`` ('' when it may)."""
        profile = self.profile
        if speed is None or profile is None:
            return ''
        reference = profile.reference_speed or self.settings.vehicle.V_x
        band = _band(dataclasses.replace(profile, reference_speed=reference), self.settings)
        if band is not None and not band[0] <= speed <= band[1]:
            return (f'the profile holds at {reference:.3g} m/s only (K_p, K_c, K_r not '
                    f'separated: identified at one speed); the car is at {speed:.3g} m/s, '
                    f'outside {band[0]:.3g} .. {band[1]:.3g} m/s')
        bucket = round(speed / CHECK_SPEED_STEP) * CHECK_SPEED_STEP
        key = (id(profile), bucket, self.settings.mode, self.settings.authority)
        if key not in self._speed_checks:
            if len(self._speed_checks) > 512:
                self._speed_checks.clear()
            found = _check(profile, self.settings, bucket)
            self._speed_checks[key] = (f'at {bucket:.3g} m/s: {found}' if found else '')
        return self._speed_checks[key]

    def step(self, t: float, curvature: float, lateral_error: float,
             wheel_angle: float, speed: Optional[float] = None, **sensors) -> ControllerOutput:
        """Take one sample [s, 1/m, m, rad] and return the assist torque (see the module).

        ``speed`` [m/s] and the sensors (``yaw_rate``, ``heading_error``,
        ``lateral_acceleration``; :mod:`steer_model.observer`) where measured.
        Never raises for bad values: they are counted and the assist fades.
        """
        s = self.settings
        self.counters['samples'] += 1
        values = (t, curvature, lateral_error, wheel_angle) + tuple(
            v for v in [speed] + list(sensors.values()) if v is not None)
        reason = ''
        torque = math.nan
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values) or \
                (speed is not None and not speed > 0):
            self.counters['nonfinite'] += 1
            reason = 'non-finite input'
        else:
            step = math.floor((t - self._origin_t) / s.dt + 0.5)
            if self._last_t is not None and self._last_t - t > s.input_timeout_s:
                self.counters['time_jumps'] += 1
                self._restart()
                self._gain = 0.0
                reason = 'time went backwards: restarted'
            elif self._last_t is not None and step <= self._last_step:
                # a step already stepped: a duplicate, out of order, or a burst
                self.counters['skipped'] += 1
                return ControllerOutput(self._assist, math.nan, self._gain,
                                        self._previous is not None, False, '')
            elif self._last_t is not None and t - self._last_t > s.input_timeout_s:
                self.counters['gaps'] += 1
                self._restart()
                self._gain = 0.0
                reason = f'input gap of {t - self._last_t:.3g} s: restarted'
            if self._last_t is None or reason:
                self._origin_t, step = float(t), 0          # a new run: a new grid
            elif step > self._last_step + 1:
                # missing samples (within input_timeout_s): the models step through them
                # with the inputs interpolated, so that they keep time with the vehicle
                missing = step - self._last_step
                before = self._last_inputs
                for j in range(1, missing):
                    self._advance(*(a + (j / missing) * (b - a) for a, b in
                                    zip(before, (curvature, lateral_error, wheel_angle))))
                self.counters['interpolated'] += missing - 1
            self._last_t = float(t)
            self._last_step = step
            self._last_inputs = (float(curvature), float(lateral_error), float(wheel_angle))
            torque = self._advance(curvature, lateral_error, wheel_angle, speed,
                                   {k: v for k, v in sensors.items() if v is not None})
        # the fade target: zero without a usable model, profile or input
        speed_reason = '' if reason == 'non-finite input' else self._speed_fade(speed)
        if speed_reason and not self.speed_reason:
            self.counters['speed_fades'] += 1
        self.speed_reason = speed_reason
        if reason == 'non-finite input':
            target = 0.0
        elif self._model is None:
            target, reason = 0.0, 'no profile'
        elif self.mismatch:
            target, reason = 0.0, self.mismatch
        elif speed_reason:
            target, reason = 0.0, speed_reason
        elif s.profile_timeout_s > 0 and self._model.profile.stamp is not None and \
                math.isfinite(t) and t - self._model.profile.stamp > s.profile_timeout_s:
            target = 0.0
            reason = (f'profile stale ({t - self._model.profile.stamp:.3g} s old, more than '
                      f'{s.profile_timeout_s:g} s)')
        else:
            target = 1.0
        self._fade_towards(target)
        desired = 0.0 if not math.isfinite(torque) else s.gain * self._gain * torque
        assist, limited = self._limit(desired)
        if limited:
            self.counters['limited'] += 1
        self._assist = assist
        return ControllerOutput(assist, torque, self._gain, self._previous is not None,
                                limited, reason if self._gain < 1.0 or target < 1.0 else '')

    def idle(self) -> ControllerOutput:
        """Fade the assist towards zero by one sample: the inputs are silent.

        The models are not stepped; the next sample after a silence longer
        than ``input_timeout_s`` restarts them.
        """
        self._fade_towards(0.0)
        desired = self._assist * (self._gain / max(self._gain + self.settings.dt /
                                                   max(self.settings.fade_s, 1e-9), 1e-12))
        assist, limited = self._limit(desired if self._gain > 0 else 0.0)
        self._assist = assist
        return ControllerOutput(assist, math.nan, self._gain, False, limited, 'inputs silent')

    def run(self, t, curvature, lateral_error, wheel_angle, speed=None,
            **sensors) -> List[ControllerOutput]:
        """Step every sample of a recording (speed, sensors optional); return the outputs."""
        n = len(t)
        speed = [None] * n if speed is None else list(speed)
        columns = {k: list(v) for k, v in sensors.items() if v is not None}
        return [self.step(float(t[k]), float(curvature[k]), float(lateral_error[k]),
                          float(wheel_angle[k]), None if speed[k] is None else float(speed[k]),
                          **{name: float(values[k]) for name, values in columns.items()})
                for k in range(n)]
