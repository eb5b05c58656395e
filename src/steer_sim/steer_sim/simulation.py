"""ROS-free core of the simulator: closed-loop lane keeping, one sample at a time.

:class:`ClosedLoopSimulation` couples a driver of :mod:`steer_model` (a named
closed-loop-stable profile, the ``salvucci-gray`` two-point driver or explicit
``K_p=..,K_c=..`` values) to the vehicle and steering column and steps the
exact discretization with the seeded signals of a scenario (road curvature,
wind gusts, driver remnant: continuous signals, first-order hold) plus an
external assist torque on the steering column (a sampled command,
zero-order hold); see :data:`steer_model.statespace.CLOSED_INPUT_HOLD`.

Time is ``t = n dt`` for the sample index ``n`` (no accumulated rounding).
The scenario is sampled one scenario period at a time (a *chunk*): chunk 0
uses ``seed`` itself, so that a run no longer than one period is identical to
:func:`steer_model.datasets.closed_loop_run`; chunk ``k > 0`` uses a seed
derived from ``(seed, k)`` (a new random road, gusts and remnant each period).
With ``duration = 0`` the simulation runs forever.

Every change of configuration is validated completely (new systems built and
checked for closed-loop stability) before anything is changed, so an invalid
or unstable request raises ``ValueError`` with the reason and leaves the
simulation exactly as it was.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Dict, Optional, Tuple

import numpy as np
from steer_model.datasets import closed_loop_system_for
from steer_model.parameters import identifiable_combinations, VehicleParameters
from steer_model.profiles import parse_driver
from steer_model.scenarios import make_scenario
from steer_model.simulate import discretize, DiscreteStepper
from steer_model.statespace import CLOSED_INPUT_HOLD, SIMPLIFIED_NMS_REFERENCE, StateSpace

__all__ = [
    'SimulationConfig',
    'Sample',
    'GroundTruth',
    'ClosedLoopSimulation',
    'RUNTIME_FIELDS',
    'chunk_seed',
]

#: Configuration fields that :meth:`ClosedLoopSimulation.reconfigure` accepts.
RUNTIME_FIELDS = ('driver', 'scenario', 'speed', 'remnant_std', 'switch_time',
                  'switch_driver', 'assist_timeout')

# States that mean the same physical quantity in two closed-loop systems of
# different structure (cybernetic model <-> Salvucci & Gray driver): the
# driver's torque on the steering wheel.  The vehicle and column states
# (V_y, r, psi_L, delta_sw, delta_sw_rate, lateral_error) share their names.
_STATE_ALIASES = {'x_3': 'arm_torque', 'arm_torque': 'x_3'}


@dataclasses.dataclass(frozen=True)
class SimulationConfig:
    """Configuration of a closed-loop run (all SI).

    Attributes
    ----------
    driver : str
        Profile name (``steer_model.profiles.simulator_profile_names()``),
        ``'salvucci-gray'`` or explicit values ``'K_p=..,K_c=..,...'``.
    scenario : str
        Scenario name (``steer_model.scenarios.scenario_names()``).
    speed : float
        Longitudinal speed V_x [m/s] (replaces the scenario's speed).
    remnant_std : float
        Standard deviation of the driver remnant torque [N m].
    seed : int
        Seed of the scenario (road, gusts, remnant), non-negative.
    dt : float
        Sample time [s].
    duration : float
        Length of the run [s]; 0 = forever.
    switch_time : float
        Simulated time [s] at which ``switch_driver`` takes the wheel;
        0 = no switch.
    switch_driver : str
        The driver after the switch ('' = no switch).
    assist_timeout : float
        An assist torque is held for this long [s] after it was set, then
        it expires (falls back to zero).
    """

    driver: str = 'smooth'
    scenario: str = 'mixed-road'
    speed: float = 25.0
    remnant_std: float = 0.2
    seed: int = 0
    dt: float = 0.01
    duration: float = 0.0
    switch_time: float = 0.0
    switch_driver: str = ''
    assist_timeout: float = 0.2

    @property
    def switch_enabled(self) -> bool:
        """Whether a driver switch is configured."""
        return bool(self.switch_driver.strip()) and self.switch_time > 0.0


@dataclasses.dataclass(frozen=True)
class Sample:
    """One simulated sample.

    Attributes
    ----------
    index : int
        Sample index n (``t = n dt``).
    t : float
        Simulated time [s].
    curvature : float
        Road curvature [1/m].
    lateral_error : float
        Lateral error [m] (left positive).
    torque : float
        Driver torque on the steering wheel, including remnant [N m].
    wheel_angle : float
        Steering-wheel angle [rad].
    assist_torque : float
        Assist torque applied to the column in this sample [N m].
    """

    index: int
    t: float
    curvature: float
    lateral_error: float
    torque: float
    wheel_angle: float
    assist_torque: float


@dataclasses.dataclass(frozen=True)
class GroundTruth:
    """The parameters of the driver at the wheel.

    ``model`` is ``'full'``, ``'simplified'`` or ``'salvucci-gray'``; the
    last has no cybernetic parameters, so its names, values and combinations
    are empty.  For a simplified driver the combinations are those of the
    equivalent full-model driver (K_r, K_t of the tuned reference block).

    Attributes
    ----------
    driver : str
        The driver as configured (name or explicit values).
    model : str
    parameter_names : tuple of str
    values : tuple of float
    combination_names : tuple of str
    combination_values : tuple of float
    speed : float
        Speed [m/s] the combinations were computed at.
    since : float
        Simulated time [s] from which this driver (at this speed) drives.
    """

    driver: str
    model: str
    parameter_names: Tuple[str, ...]
    values: Tuple[float, ...]
    combination_names: Tuple[str, ...]
    combination_values: Tuple[float, ...]
    speed: float
    since: float


def chunk_seed(seed: int, chunk: int) -> int:
    """Seed of scenario chunk ``chunk`` (``seed`` itself for chunk 0)."""
    if chunk == 0:
        return int(seed)
    return int(np.random.SeedSequence([int(seed), int(chunk)]).generate_state(1)[0])


@dataclasses.dataclass(frozen=True)
class _Driver:
    """A validated driver: its spec and discrete closed-loop system."""

    text: str
    spec: object
    system: StateSpace


def _finite(name: str, value, lower: float, strict: bool = False, unit: str = '') -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f'{name} must be a number, got {value!r}') from None
    if not math.isfinite(value):
        raise ValueError(f'{name} must be finite, got {value!r}')
    if value < lower or (strict and value == lower):
        relation = '>' if strict else '>='
        raise ValueError(f'{name} must be {relation} {lower:g}{unit}, got {value!r}')
    return value


def _build_driver(text: str, vehicle: VehicleParameters, dt: float, role: str) -> _Driver:
    """Parse, build, check and discretize one driver (``ValueError`` with the reason)."""
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f'{role} must be a profile name, salvucci-gray or explicit values, '
                         f'got {text!r}')
    try:
        spec = parse_driver(text)
        system = closed_loop_system_for(spec, vehicle)
    except ValueError as exc:
        raise ValueError(f'{role} {text!r} rejected at {vehicle.V_x:g} m/s: {exc}') from None
    return _Driver(text, spec, discretize(system, dt, CLOSED_INPUT_HOLD))


class ClosedLoopSimulation:
    """Closed-loop human-vehicle simulation stepped one sample at a time.

    Parameters
    ----------
    config : SimulationConfig
        Validated on construction (``ValueError`` with the reason).

    Notes
    -----
    At the switch (the first sample with ``t >= switch_time``) the switch
    driver takes the wheel with the vehicle's state unchanged: a driver of
    the same structure keeps the whole state (``DiscreteStepper.replace_system``);
    between the cybernetic model and the two-point driver the vehicle,
    steering-column and lateral-error states carry over by name, as does the
    driver's torque (x_3 <-> arm_torque), and the new driver's other internal
    states start at zero.
    """

    def __init__(self, config: SimulationConfig = SimulationConfig()):
        self._validate_static(config)
        vehicle = VehicleParameters(V_x=_finite('speed', config.speed, 0.0, True, ' m/s'))
        self._validate_runtime(config)
        scenario = make_scenario(config.scenario)
        driver = _build_driver(config.driver, vehicle, config.dt, 'driver')
        switch = (_build_driver(config.switch_driver, vehicle, config.dt, 'switch_driver')
                  if config.switch_driver.strip() else None)
        self.config = config
        self._vehicle = vehicle
        self._scenario = scenario
        self._driver = driver
        self._switch = switch
        self._switched = False
        self._switched_at: Optional[float] = None
        self._stepper = DiscreteStepper(driver.system)
        self._n = 0
        self._total = (None if config.duration == 0.0
                       else int(round(config.duration / config.dt)))
        self._chunk_cache: Dict[Tuple[str, int], Tuple[np.ndarray, ...]] = {}
        self._assist_value = 0.0
        self._assist_until = -1          # sample index from which the assist has expired
        self._assist_received = False
        self.assist_expirations = 0
        self._since = 0.0
        #: Incremented whenever the ground truth changes (switch, driver, speed).
        self.truth_version = 0

    # ------------------------------------------------------------------ validation
    @staticmethod
    def _validate_static(config: SimulationConfig) -> None:
        _finite('dt', config.dt, 0.0, True, ' s')
        if config.dt > 1.0:
            raise ValueError(f'dt must be at most 1 s, got {config.dt!r}')
        _finite('duration', config.duration, 0.0, unit=' s (0 = forever)')
        if config.duration != 0.0 and int(round(config.duration / config.dt)) < 1:
            raise ValueError(f'duration {config.duration!r} s is shorter than one sample '
                             f'({config.dt!r} s)')
        if (isinstance(config.seed, bool) or not isinstance(config.seed, (int, np.integer))
                or config.seed < 0):
            raise ValueError(f'seed must be a non-negative integer, got {config.seed!r}')

    @staticmethod
    def _validate_runtime(config: SimulationConfig) -> None:
        _finite('remnant_std', config.remnant_std, 0.0, unit=' N m')
        _finite('switch_time', config.switch_time, 0.0, unit=' s (0 = no switch)')
        _finite('assist_timeout', config.assist_timeout, 0.0, True, ' s')
        if not isinstance(config.switch_driver, str):
            raise ValueError(f'switch_driver must be a string, got {config.switch_driver!r}')
        make_scenario(config.scenario)

    # ------------------------------------------------------------------ properties
    @property
    def dt(self) -> float:
        """Sample time [s]."""
        return self.config.dt

    @property
    def index(self) -> int:
        """Index of the next sample."""
        return self._n

    @property
    def t(self) -> float:
        """Simulated time [s] of the next sample."""
        return self._n * self.config.dt

    @property
    def done(self) -> bool:
        """Whether ``duration`` has been simulated (never for duration 0)."""
        return self._total is not None and self._n >= self._total

    @property
    def total_samples(self) -> Optional[int]:
        """Number of samples of the run (``None`` = forever)."""
        return self._total

    @property
    def driver_text(self) -> str:
        """The driver at the wheel, as configured (name or explicit values)."""
        return self._driver.text

    @property
    def switched(self) -> bool:
        """Whether the configured switch has happened."""
        return self._switched

    @property
    def switched_at(self) -> Optional[float]:
        """Simulated time [s] of the switch (``None`` before it)."""
        return self._switched_at

    @property
    def switch_pending(self) -> bool:
        """Whether a switch is configured and has not happened yet."""
        return self.config.switch_enabled and self._switch is not None and not self._switched

    @property
    def state(self) -> np.ndarray:
        """State vector of the closed loop (a copy)."""
        return self._stepper.x.copy()

    @property
    def state_names(self) -> Tuple[str, ...]:
        """Names of the state vector's entries."""
        return tuple(self._stepper.system.state_names)

    # ------------------------------------------------------------------ assist
    def set_assist(self, value: float) -> None:
        """Set the assist torque [N m] from the next sample on.

        The value is held for ``assist_timeout`` seconds of simulated time
        (``ceil(assist_timeout / dt)`` samples), then it expires to zero
        unless a new value arrives.  Non-finite values raise ``ValueError``.
        """
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f'assist torque must be finite, got {value!r}')
        hold = max(1, int(math.ceil(self.config.assist_timeout / self.config.dt - 1e-9)))
        self._assist_value = value
        self._assist_until = self._n + hold
        self._assist_received = True

    def assist_active(self) -> bool:
        """Whether an assist torque is applied to the next sample."""
        return self._assist_received and self._n < self._assist_until

    @property
    def assist_torque(self) -> float:
        """Assist torque [N m] the next sample gets (0 when none or expired)."""
        return self._assist_value if self.assist_active() else 0.0

    @property
    def assist_expired(self) -> bool:
        """Whether an assist torque was received and has expired since."""
        return self._assist_received and not self.assist_active()

    # ------------------------------------------------------------------ scenario
    def _chunk_length(self, scenario) -> int:
        return max(1, int(round(scenario.default_duration / self.config.dt)))

    def _signals(self, n: int) -> Tuple[float, float, float]:
        """Curvature [1/m], lateral force [N], unit remnant of sample ``n``."""
        scenario = self._scenario
        length = self._chunk_length(scenario)
        chunk, offset = divmod(n, length)
        key = (scenario.name, chunk)
        arrays = self._chunk_cache.get(key)
        if arrays is None:
            count = length
            if self._total is not None:
                count = min(length, self._total - chunk * length)
            signals = scenario.sample(count * self.config.dt, self.config.dt,
                                      chunk_seed(self.config.seed, chunk), remnant_std=1.0)
            arrays = (signals.curvature, signals.lateral_force, signals.remnant_torque)
            # keep this chunk and the one before: the first-order hold reads
            # the next sample, which may lie in the next chunk
            self._chunk_cache = {k: v for k, v in self._chunk_cache.items()
                                 if k[0] == scenario.name and k[1] == chunk - 1}
            self._chunk_cache[key] = arrays
        return float(arrays[0][offset]), float(arrays[1][offset]), float(arrays[2][offset])

    # ------------------------------------------------------------------ stepping
    def _take_wheel(self, new: _Driver) -> None:
        """Give the wheel to ``new`` keeping the vehicle state."""
        old_system = self._stepper.system
        if (new.system.A.shape == old_system.A.shape
                and tuple(new.system.state_names) == tuple(old_system.state_names)):
            self._stepper.replace_system(new.system)
        else:
            old_names = list(old_system.state_names)
            x_old = self._stepper.x
            x_new = np.zeros(new.system.A.shape[0])
            for i, name in enumerate(new.system.state_names):
                source = name if name in old_names else _STATE_ALIASES.get(name)
                if source in old_names:
                    x_new[i] = x_old[old_names.index(source)]
            self._stepper = DiscreteStepper(new.system, x_new)
        self._driver = new
        self._since = self.t
        self.truth_version += 1

    def step(self) -> Sample:
        """Simulate the next sample and return it (``RuntimeError`` when done)."""
        if self.done:
            raise RuntimeError(f'the simulation has finished ({self.config.duration:g} s)')
        n = self._n
        t = n * self.config.dt
        if self.switch_pending and t >= self.config.switch_time:
            self._take_wheel(self._switch)
            self._switched = True
            self._switched_at = t
        curvature, force, remnant = self._signals(n)
        was_active = self.assist_active()
        assist = self._assist_value if was_active else 0.0
        std = self.config.remnant_std
        inputs = (curvature, force, std * remnant, assist)
        if self._total is not None and n + 1 >= self._total:
            upcoming = inputs        # the last sample: nothing depends on the next state
        else:
            next_curvature, next_force, next_remnant = self._signals(n + 1)
            upcoming = (next_curvature, next_force, std * next_remnant, assist)
        y = self._stepper.step(inputs, upcoming)
        self._n = n + 1
        if was_active and not self.assist_active():
            self.assist_expirations += 1
        return Sample(n, t, curvature, float(y[2]), float(y[0]), float(y[1]), assist)

    # ------------------------------------------------------------------ ground truth
    def ground_truth(self) -> GroundTruth:
        """Return the parameters of the driver at the wheel now."""
        spec = self._driver.spec
        speed = self._vehicle.V_x
        if spec.model == 'salvucci-gray':
            return GroundTruth(self._driver.text, spec.model, (), (), (), (), speed,
                               self._since)
        names = tuple(spec.values)
        if spec.model == 'full':
            full = dict(spec.values)
        else:
            full = dict(spec.values)
            full.update(SIMPLIFIED_NMS_REFERENCE)
        combinations = identifiable_combinations(full, speed)
        return GroundTruth(self._driver.text, spec.model, names,
                           tuple(float(spec.values[k]) for k in names),
                           tuple(combinations), tuple(float(v) for v in combinations.values()),
                           speed, self._since)

    # ------------------------------------------------------------------ run-time changes
    def reconfigure(self, **changes) -> None:
        """Change run-time fields (:data:`RUNTIME_FIELDS`) atomically.

        Everything is validated (new drivers built and checked for stability
        at the new speed) before anything changes; on ``ValueError`` the
        simulation is unchanged.

        - ``driver``: that driver takes the wheel now (vehicle state kept).
        - ``speed``: the systems are rebuilt at the new V_x (state kept).
        - ``scenario``: the signals come from the new scenario from the next
          sample on (same seed, same chunk grid in time).
        - ``switch_time`` / ``switch_driver``: (re)arm the switch; the time
          must lie after the current simulated time.  A non-empty
          ``switch_driver`` is validated even while ``switch_time`` is 0.
        - ``remnant_std``, ``assist_timeout``: from the next sample on.
        """
        unknown = [k for k in changes if k not in RUNTIME_FIELDS]
        if unknown:
            raise ValueError(f'cannot change {", ".join(unknown)} at run time '
                             f'(changeable: {", ".join(RUNTIME_FIELDS)})')
        if not changes:
            return
        config = dataclasses.replace(self.config, **changes)
        self._validate_runtime(config)
        speed = _finite('speed', config.speed, 0.0, True, ' m/s')
        vehicle = (self._vehicle if speed == self._vehicle.V_x
                   else VehicleParameters(V_x=speed))
        scenario = make_scenario(config.scenario)
        new_speed = vehicle is not self._vehicle

        # The driver at the wheel after the change.
        if 'driver' in changes:
            current = _build_driver(config.driver, vehicle, config.dt, 'driver')
        elif new_speed:
            role = 'switch_driver' if self._switched else 'driver'
            current = _build_driver(self._driver.text, vehicle, config.dt, role)
        else:
            current = None

        switch_changed = 'switch_time' in changes or 'switch_driver' in changes
        if switch_changed and config.switch_enabled and config.switch_time <= self.t:
            raise ValueError(f'switch_time {config.switch_time:g} s is not after the current '
                             f'simulated time {self.t:g} s')
        rearm = switch_changed
        if not config.switch_driver.strip():
            switch = None
        elif rearm or (new_speed and not self._switched):
            switch = _build_driver(config.switch_driver, vehicle, config.dt, 'switch_driver')
        else:
            switch = self._switch

        # Everything is valid: apply.
        self.config = config
        self._vehicle = vehicle
        self._scenario = scenario
        if current is not None:
            self._take_wheel(current)
        self._switch = switch
        if rearm:
            self._switched = False
            self._switched_at = None
