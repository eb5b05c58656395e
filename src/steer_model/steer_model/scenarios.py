"""Driving scenarios: road curvature, speed, wind gusts and driver remnant, all seeded.

A :class:`Scenario` samples everything a closed-loop run needs on a time grid,
the speed as a profile ``V_x(t)``: constant for most scenarios, and for the
``*-speed`` ones a driver's speed (:func:`speed_profile`: slower in bends,
accelerating out of them, cruising at changing speeds, within 10 to 30 m/s and
2 m/s^2), which makes a run frozen-speed LPV (:mod:`steer_model.lpv`).
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Dict, Optional

import numpy as np
import scipy.signal

__all__ = [
    'Scenario',
    'ScenarioSignals',
    'SCENARIOS',
    'scenario_names',
    'make_scenario',
    'bend_curvature',
    'gust_force',
    'remnant_torque',
    'speed_profile',
]


def _smoothstep(x: np.ndarray) -> np.ndarray:
    """Raised-cosine ramp from 0 (x <= 0) to 1 (x >= 1), C1-continuous."""
    x = np.clip(x, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * x)


def bend_curvature(t: np.ndarray, start: float, duration: float, curvature: float,
                   ramp: float) -> np.ndarray:
    """Curvature [1/m] of one bend with smooth entry and exit.

    The curvature ramps from 0 to ``curvature`` over ``ramp`` seconds
    (a raised cosine, like a clothoid with smoothed ends), stays, and ramps
    back to 0, the whole bend lasting ``duration`` seconds from ``start``.
    """
    entry = _smoothstep((t - start) / ramp)
    exit_ = _smoothstep((t - (start + duration - ramp)) / ramp)
    return curvature * (entry - exit_)


def gust_force(t: np.ndarray, start: float, duration: float, amplitude: float) -> np.ndarray:
    """Return a ``1 - cos`` lateral wind gust [N] at the centre of gravity."""
    phase = np.clip((t - start) / duration, 0.0, 1.0)
    inside = (t >= start) & (t <= start + duration)
    return np.where(inside, amplitude * 0.5 * (1.0 - np.cos(2.0 * np.pi * phase)), 0.0)


def remnant_torque(t: np.ndarray, std: float, bandwidth: float,
                   rng: np.random.Generator) -> np.ndarray:
    """Driver remnant: white noise through a 2nd-order Butterworth low-pass [N m].

    Parameters
    ----------
    std : float
        Standard deviation of the filtered noise [N m].
    bandwidth : float
        Cut-off frequency [Hz].
    """
    if std == 0.0 or t.size < 2:
        return np.zeros_like(t)
    dt = float(t[1] - t[0])
    nyquist = 0.5 / dt
    b, a = scipy.signal.butter(2, min(bandwidth / nyquist, 0.99))
    white = rng.standard_normal(t.size + 200)
    filtered = scipy.signal.lfilter(b, a, white)[200:]
    return std * filtered / filtered.std()


def speed_profile(t: np.ndarray, curvature: np.ndarray, rng: np.random.Generator,
                  low: float = 10.0, high: float = 30.0, max_acceleration: float = 2.0,
                  max_lateral_acceleration: float = 3.0) -> np.ndarray:
    """Return a driver's speed [m/s] on a road: slower in bends, faster out of them.

    Cruise speeds drawn between ``low`` and ``high`` every 8 to 20 s, capped
    in bends so that ``V^2 |rho|`` stays below ``max_lateral_acceleration``
    (looking 3 s ahead: the driver brakes before the bend), then limited to
    ``|dV/dt| <= max_acceleration`` by a forward and a backward pass and
    smoothed over 2 s (so the acceleration changes smoothly too).

    Parameters
    ----------
    t : ndarray, shape (N,)
        Uniform time [s].
    curvature : ndarray, shape (N,)
        Road curvature [1/m].
    rng : numpy.random.Generator
    low, high : float
        Speed range [m/s].
    max_acceleration : float
        Largest longitudinal acceleration and deceleration [m/s^2].
    max_lateral_acceleration : float
        Largest lateral acceleration in bends [m/s^2].
    """
    n = t.size
    if n < 2:
        return np.full(n, 0.5 * (low + high))
    dt = float(t[1] - t[0])
    cruise = np.empty(n)
    start = 0
    while start < n:
        length = max(1, int(round(rng.uniform(8.0, 20.0) / dt)))
        cruise[start:start + length] = rng.uniform(low, high)
        start += length
    ahead = max(1, int(round(3.0 / dt)))
    padded = np.concatenate([np.abs(curvature), np.full(ahead, np.abs(curvature[-1]))])
    window = np.lib.stride_tricks.sliding_window_view(padded, ahead + 1)[:n].max(axis=1)
    with np.errstate(divide='ignore'):
        bend = np.sqrt(max_lateral_acceleration / np.maximum(window, 1e-9))
    target = np.clip(np.minimum(cruise, bend), low, high)
    step = max_acceleration * dt * 0.9       # headroom for the smoothing below
    speed = target.copy()
    for k in range(1, n):                    # accelerate no faster than the limit
        speed[k] = min(speed[k], speed[k - 1] + step)
    for k in range(n - 2, -1, -1):           # brake no harder than the limit
        speed[k] = min(speed[k], speed[k + 1] + step)
    width = max(1, int(round(2.0 / dt)))
    kernel = np.ones(width) / width
    smooth = np.convolve(np.pad(speed, (width, width), mode='edge'), kernel, mode='same')
    return np.clip(smooth[width:width + n], low, high)


@dataclasses.dataclass
class ScenarioSignals:
    """Sampled scenario signals, each of shape (N,).

    Attributes: ``t`` time [s], ``curvature`` [1/m], ``lateral_force`` [N],
    ``remnant_torque`` [N m], ``speed`` [m/s].
    """

    t: np.ndarray
    curvature: np.ndarray
    lateral_force: np.ndarray
    remnant_torque: np.ndarray
    speed: np.ndarray

    def closed_loop_inputs(self, assist_torque: Optional[np.ndarray] = None) -> np.ndarray:
        """Return the inputs of the closed-loop structure, shape (N, 4)."""
        assist = np.zeros_like(self.t) if assist_torque is None else assist_torque
        return np.column_stack([self.curvature, self.lateral_force, self.remnant_torque,
                                assist])


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A named, seeded driving scenario.

    Attributes
    ----------
    name : str
    description : str
    default_duration : float
        Natural length of the scenario [s]; the road repeats after it.
    speed : float
        Longitudinal speed [m/s]: the constant speed, or the nominal one of a
        speed profile.
    curvature_fn : callable
        ``curvature_fn(t, rng) -> curvature [1/m]`` over one period.
    gusts : bool
        Whether seeded random wind gusts are added.
    gust_amplitude : float
        Largest gust [N].
    varying_speed : bool
        The speed follows :func:`speed_profile` (10 to 30 m/s) instead of
        being constant.
    """

    name: str
    description: str
    default_duration: float
    speed: float
    curvature_fn: Callable
    gusts: bool = False
    gust_amplitude: float = 800.0
    varying_speed: bool = False

    def sample(self, duration: Optional[float] = None, dt: float = 0.01, seed: int = 0,
               remnant_std: float = 0.0, remnant_bandwidth: float = 2.0) -> ScenarioSignals:
        """Sample the scenario on ``t = 0, dt, ...`` for ``duration`` seconds.

        Parameters
        ----------
        duration : float, optional
            Length [s]; default ``default_duration``.
        dt : float
            Sample time [s].
        seed : int
            Seed of the random road (where random), gusts and remnant.
        remnant_std : float
            Standard deviation of the driver remnant torque [N m].
        remnant_bandwidth : float
            Remnant low-pass cut-off [Hz].
        """
        duration = self.default_duration if duration is None else float(duration)
        if not (duration > 0 and np.isfinite(duration)):
            raise ValueError(f'duration must be positive, got {duration!r}')
        if not (dt > 0 and np.isfinite(dt)):
            raise ValueError(f'dt must be positive, got {dt!r}')
        n = int(round(duration / dt))
        t = np.arange(n) * dt
        road_rng = np.random.default_rng([seed, 1])
        gust_rng = np.random.default_rng([seed, 2])
        remnant_rng = np.random.default_rng([seed, 3])
        curvature = self.curvature_fn(np.mod(t, self.default_duration), road_rng)
        force = np.zeros_like(t)
        if self.gusts:
            start = 3.0 + gust_rng.uniform(0, 4)
            while start < duration:
                length = gust_rng.uniform(1.0, 3.0)
                force += gust_force(t, start, length,
                                    gust_rng.choice([-1, 1]) * self.gust_amplitude
                                    * gust_rng.uniform(0.5, 1.0))
                start += length + gust_rng.uniform(3.0, 9.0)
        remnant = remnant_torque(t, remnant_std, remnant_bandwidth, remnant_rng)
        if self.varying_speed:
            speed = speed_profile(t, curvature, np.random.default_rng([seed, 5]))
        else:
            speed = np.full_like(t, self.speed)
        return ScenarioSignals(t, curvature, force, remnant, speed)


def _curvy_road(t, rng):
    """Thesis-like 50 s curvy road: left, right, left bends of 300 to 500 m radius."""
    return (bend_curvature(t, 2.0, 11.0, 1 / 300, 3.0)
            + bend_curvature(t, 15.0, 10.0, -1 / 250, 3.0)
            + bend_curvature(t, 27.0, 8.0, 1 / 400, 2.5)
            + bend_curvature(t, 37.0, 11.0, -1 / 500, 3.5))


def _mixed_road(t, rng):
    """300 s of random bends (seeded): radius 200 to 1000 m, gentle and sharp."""
    curvature = np.zeros_like(t)
    start = 3.0
    period = 300.0
    while start < period - 8.0:
        duration = rng.uniform(5.0, 16.0)
        duration = min(duration, period - start - 1.0)
        radius = rng.uniform(200.0, 1000.0)
        ramp = min(rng.uniform(1.5, 4.0), duration / 2.0)
        curvature += bend_curvature(t, start, duration, rng.choice([-1, 1]) / radius, ramp)
        start += duration + rng.uniform(0.5, 6.0)
    return curvature


def _straight(t, rng):
    return np.zeros_like(t)


SCENARIOS: Dict[str, Scenario] = {
    'curvy-road': Scenario('curvy-road', 'thesis-like 50 s curvy road at 25 m/s: four bends '
                           'of 250 to 500 m radius with smooth entries', 50.0, 25.0,
                           _curvy_road),
    'mixed-road': Scenario('mixed-road', '300 s of random bends (seeded, 200 to 1000 m radius) '
                           'with wind gusts at 25 m/s', 300.0, 25.0, _mixed_road, gusts=True),
    'windy-straight': Scenario('windy-straight', 'a straight road with seeded lateral wind '
                               'gusts (1 - cos, up to 1.2 kN) at 25 m/s', 60.0, 25.0, _straight,
                               gusts=True, gust_amplitude=1200.0),
    'curvy-windy': Scenario('curvy-windy', 'the curvy road with seeded wind gusts', 50.0, 25.0,
                            _curvy_road, gusts=True),
    'mixed-road-speed': Scenario('mixed-road-speed', 'the mixed road with wind gusts at a '
                                 'speed that changes (10 to 30 m/s, slower in bends, |a| <= '
                                 '2 m/s^2)', 300.0, 20.0, _mixed_road, gusts=True,
                                 varying_speed=True),
    'curvy-road-speed': Scenario('curvy-road-speed', 'the curvy road at a speed that changes '
                                 '(10 to 30 m/s, |a| <= 2 m/s^2)', 50.0, 20.0, _curvy_road,
                                 varying_speed=True),
}


def scenario_names() -> list:
    """Names of the built-in scenarios."""
    return sorted(SCENARIOS)


def make_scenario(name: str) -> Scenario:
    """Return the built-in scenario ``name`` (``ValueError`` if unknown)."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f'unknown scenario {name!r}; known: {", ".join(scenario_names())}') \
            from None
