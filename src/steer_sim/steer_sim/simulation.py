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

Any car, any speed, the sensors it has.  ``vehicle`` names a shipped vehicle
or a vehicle file (:mod:`steer_model.vehicles`).  ``speed`` > 0 is a constant
speed; 0 takes the scenario's speed profile (the ``*-speed`` scenarios: 10 to
30 m/s) or, for a scenario of constant speed, the vehicle's default speed.  At
a changing speed every sample interval is simulated at its mean speed
(frozen-speed LPV, :mod:`steer_model.lpv`), as
:func:`steer_model.datasets.closed_loop_run` does.  The wind acts
``wind_lever_arm`` ahead of the centre of gravity (a centre of pressure: a
lateral force and a yaw moment).  Each :class:`Sample` also carries what a car
measures besides the thesis's signals -- speed, yaw rate, heading error to the
lane, lateral acceleration -- and every measured signal gets seeded white
noise of :class:`SensorNoise` (none by default here; the ``simulator`` node's
defaults are a real car's sensors).  The noise never enters the dynamics.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Dict, Optional, Tuple

import numpy as np
from steer_model.datasets import closed_loop_system_for
from steer_model.lpv import speed_basis
from steer_model.parameters import identifiable_combinations, VehicleParameters
from steer_model.profiles import parse_driver
from steer_model.scenarios import make_scenario
from steer_model.simulate import discretize, DiscreteStepper
from steer_model.statespace import CLOSED_INPUT_HOLD, SIMPLIFIED_NMS_REFERENCE, StateSpace
from steer_model.vehicles import VehicleFileError, load_vehicle

__all__ = [
    'SensorNoise',
    'REALISTIC_NOISE',
    'DEFAULT_WIND_LEVER_ARM',
    'SimulationConfig',
    'Sample',
    'GroundTruth',
    'ClosedLoopSimulation',
    'RUNTIME_FIELDS',
    'chunk_seed',
]

#: Configuration fields that :meth:`ClosedLoopSimulation.reconfigure` accepts.
RUNTIME_FIELDS = ('driver', 'scenario', 'speed', 'remnant_std', 'switch_time',
                  'switch_driver', 'assist_timeout', 'hands_off')

#: A side wind's centre of pressure on a car lies ahead of its centre of gravity;
#: 0.3 m is a typical saloon's (the ``simulator`` node's default) [m].
DEFAULT_WIND_LEVER_ARM = 0.3


@dataclasses.dataclass(frozen=True)
class SensorNoise:
    """Standard deviation of the white noise on each measured signal (SI; 0: exact).

    Attributes
    ----------
    curvature : float
        [1/m] (a lane camera's or a map's estimate of the road's curvature).
    lateral_error : float
        [m] (lane camera).
    torque : float
        [N m] (steering-torque sensor).
    wheel_angle : float
        [rad] (steering-wheel angle sensor).
    speed : float
        [m/s] (wheel speeds on CAN).
    yaw_rate : float
        [rad/s] (the ESC's gyro).
    heading_error : float
        [rad] (lane camera).
    lateral_acceleration : float
        [m/s^2] (the ESC's accelerometer).
    """

    curvature: float = 0.0
    lateral_error: float = 0.0
    torque: float = 0.0
    wheel_angle: float = 0.0
    speed: float = 0.0
    yaw_rate: float = 0.0
    heading_error: float = 0.0
    lateral_acceleration: float = 0.0

    def __post_init__(self):
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f'{field.name} noise must be a finite standard deviation '
                                 f'>= 0, got {value!r}')

    @property
    def any(self) -> bool:
        """Whether any signal gets noise."""
        return any(getattr(self, f.name) > 0 for f in dataclasses.fields(self))


#: A real car's sensors (the ``simulator`` node's defaults; see ``steer_sim/README.md``):
#: lateral error 1 cm, wheel angle 1 mrad, torque 0.02 N m, yaw rate 2 mrad/s,
#: heading 2 mrad, speed 0.05 m/s, lateral acceleration 0.05 m/s^2, curvature 1e-5 1/m.
REALISTIC_NOISE = SensorNoise(curvature=1e-5, lateral_error=0.01, torque=0.02,
                              wheel_angle=0.001, speed=0.05, yaw_rate=0.002,
                              heading_error=0.002, lateral_acceleration=0.05)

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
        Longitudinal speed V_x [m/s], constant (replaces the scenario's); 0:
        the scenario's speed profile, or the vehicle's default speed.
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
    hands_off : bool
        The human lets go of the wheel: the driver's torque (and remnant) no
        longer acts on the column and the torque sensor reads zero; only the
        assist torque steers (automated driving).  The driver model keeps
        running unseen, so taking the wheel back is smooth.
    vehicle : str
        A shipped vehicle's name or a vehicle file; empty: the thesis's car.
    wind_lever_arm : float
        Where the wind acts ahead of the centre of gravity [m].
    noise : SensorNoise
        Measurement noise of the published signals (seeded from ``seed``).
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
    hands_off: bool = False
    vehicle: str = ''
    wind_lever_arm: float = 0.0
    noise: SensorNoise = SensorNoise()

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
    speed : float
        Speed [m/s].
    yaw_rate : float
        [rad/s].
    heading_error : float
        Heading to the lane psi_L [rad].
    lateral_acceleration : float
        At the centre of gravity, ``V_y' + V_x r`` [m/s^2].

    The measured signals (all but ``index``, ``t`` and ``assist_torque``)
    carry the configured :class:`SensorNoise`.
    """

    index: int
    t: float
    curvature: float
    lateral_error: float
    torque: float
    wheel_angle: float
    assist_torque: float
    speed: float = 0.0
    yaw_rate: float = 0.0
    heading_error: float = 0.0
    lateral_acceleration: float = 0.0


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
        Speed [m/s] the combinations were computed at (a speed profile's
        nominal speed when the speed changes).
    since : float
        Simulated time [s] from which this driver (at this speed) drives.
    vehicle : str
        The vehicle's name.
    varying_speed : bool
        Whether the speed follows the scenario's profile.
    """

    driver: str
    model: str
    parameter_names: Tuple[str, ...]
    values: Tuple[float, ...]
    combination_names: Tuple[str, ...]
    combination_values: Tuple[float, ...]
    speed: float
    since: float
    vehicle: str = 'thesis-sedan'
    varying_speed: bool = False


def chunk_seed(seed: int, chunk: int) -> int:
    """Seed of scenario chunk ``chunk`` (``seed`` itself for chunk 0)."""
    if chunk == 0:
        return int(seed)
    return int(np.random.SeedSequence([int(seed), int(chunk)]).generate_state(1)[0])


@dataclasses.dataclass(frozen=True)
class _Driver:
    """A validated driver: its spec and discrete closed-loop systems.

    ``system``, ``hands_off``: at the vehicle's speed; ``row``: row 0 of the
    continuous ``A`` and ``B`` there (``V_y'``, for the lateral acceleration); ``basis``,
    ``hands_off_basis``: at any speed (:func:`steer_model.lpv.speed_basis`),
    for a speed that changes (``None`` at a constant speed).
    """

    text: str
    spec: object
    system: StateSpace
    hands_off: StateSpace
    row: tuple = ()
    basis: object = None
    hands_off_basis: object = None


def hands_off_system(system: StateSpace) -> StateSpace:
    """Return the closed loop with the human's hands off the wheel (continuous or discrete).

    The driver's torque state (``x_3``, or ``arm_torque`` of the two-point
    driver) no longer drives the steering column, the remnant input no
    longer acts, and the measured torque output reads zero; the state vector
    is the same, so a run can switch between the two at any sample.
    """
    names = list(system.state_names)
    torque = names.index('x_3') if 'x_3' in names else names.index('arm_torque')
    rate = names.index('delta_sw_rate')
    remnant = list(system.input_names).index('remnant_torque')
    A = np.array(system.A, dtype=float)
    B = np.array(system.B, dtype=float)
    A[..., rate, torque] = 0.0
    B[..., rate, remnant] = 0.0
    C = np.array(system.C, dtype=float)
    D = np.array(system.D, dtype=float)
    C[0, :] = 0.0
    D[0, :] = 0.0
    return dataclasses.replace(system, A=A, B=B, C=C, D=D)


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


def _build_driver(text: str, vehicle: VehicleParameters, dt: float, role: str,
                  wind_lever_arm: float = 0.0, speeds=None) -> _Driver:
    """Parse, build, check and discretize one driver (``ValueError`` with the reason).

    ``speeds`` (an array): the speeds of a run whose speed changes; the driver
    must keep the lane stably at each (frozen), and gets its speed bases.
    """
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f'{role} must be a profile name, salvucci-gray or explicit values, '
                         f'got {text!r}')
    try:
        spec = parse_driver(text)
        system = closed_loop_system_for(spec, vehicle, wind_lever_arm)
    except ValueError as exc:
        raise ValueError(f'{role} {text!r} rejected at {vehicle.V_x:g} m/s: {exc}') from None
    basis = hands_off_basis = None
    if speeds is not None:
        def build(v):
            return closed_loop_system_for(spec, v, wind_lever_arm, check=False)
        basis = speed_basis(build, vehicle)
        hands_off_basis = speed_basis(lambda v: hands_off_system(build(v)), vehicle)
        grid = np.unique(np.round(np.asarray(speeds, dtype=float), 2))
        worst = np.linalg.eigvals(basis.matrices(grid)[0]).real.max(axis=-1)
        if np.any(worst >= 0):
            k = int(np.argmax(worst))
            raise ValueError(f'{role} {text!r} rejected: it does not keep the lane stably at '
                             f'{grid[k]:.4g} m/s (closed-loop eigenvalue real part '
                             f'{worst[k]:+.3f} 1/s), a speed of the scenario')
    return _Driver(text, spec, discretize(system, dt, CLOSED_INPUT_HOLD),
                   discretize(hands_off_system(system), dt, CLOSED_INPUT_HOLD),
                   (np.array(system.A[0]), np.array(system.B[0])), basis, hands_off_basis)


#: Sample intervals discretized at a time at a changing speed (one batched exponential).
_SPEED_BLOCK = 256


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
        self._validate_runtime(config)
        self._base_vehicle = self._load_vehicle(config)
        scenario = make_scenario(config.scenario)
        vehicle, speeds = self._speed_mode(config, scenario)
        lever = float(config.wind_lever_arm)
        driver = _build_driver(config.driver, vehicle, config.dt, 'driver', lever, speeds)
        switch = (_build_driver(config.switch_driver, vehicle, config.dt, 'switch_driver',
                                lever, speeds)
                  if config.switch_driver.strip() else None)
        self.config = config
        self._vehicle = vehicle
        self._varying = speeds is not None
        self._scenario = scenario
        self._driver = driver
        self._switch = switch
        self._switched = False
        self._switched_at: Optional[float] = None
        self._stepper = DiscreteStepper(driver.hands_off if config.hands_off else driver.system)
        self._blocks: Dict[int, Tuple[np.ndarray, ...]] = {}
        self._n = 0
        self._total = (None if config.duration == 0.0
                       else int(round(config.duration / config.dt)))
        self._chunk_cache: Dict[Tuple[str, int], Tuple[np.ndarray, ...]] = {}
        self._noise_rng = np.random.default_rng([int(config.seed), 7])
        self._assist_value = 0.0
        self._assist_until = -1          # sample index from which the assist has expired
        self._assist_received = False
        self.assist_expirations = 0
        self._since = 0.0
        #: Incremented whenever the ground truth changes (switch, driver, speed).
        self.truth_version = 0

    @staticmethod
    def _load_vehicle(config: SimulationConfig) -> VehicleParameters:
        if not isinstance(config.vehicle, str):
            raise ValueError(f'vehicle must be a name or a file path, got {config.vehicle!r}')
        try:
            return load_vehicle(config.vehicle.strip() or None).parameters
        except VehicleFileError as exc:
            raise ValueError(f'vehicle: {exc}') from None

    def _speed_mode(self, config: SimulationConfig, scenario):
        """Return the vehicle at the run's speed (or nominal speed) and a varying run's speeds.

        ``speed`` > 0: that speed, constant.  0: the scenario's speed profile
        (its speeds are returned, 10 to 30 m/s) or, for a scenario of constant
        speed, the vehicle's default speed.
        """
        speed = _finite('speed', config.speed, 0.0, unit=' m/s (0: the scenario\'s or the '
                        'vehicle\'s)')
        base = self._base_vehicle
        if speed > 0.0:
            return (base if speed == base.V_x else base.replace(V_x=speed)), None
        if scenario.varying_speed:
            return base.replace(V_x=float(scenario.speed)), np.linspace(10.0, 30.0, 81)
        return base, None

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
        if not isinstance(config.hands_off, (bool, np.bool_)):
            raise ValueError(f'hands_off must be true or false, got {config.hands_off!r}')
        make_scenario(config.scenario)
        _finite('wind_lever_arm', config.wind_lever_arm, -10.0, unit=' m')
        if not isinstance(config.noise, SensorNoise):
            raise ValueError('noise must be a SensorNoise')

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
    def vehicle(self) -> VehicleParameters:
        """Return the car; its ``V_x`` is the constant or nominal speed."""
        return self._vehicle

    @property
    def varying_speed(self) -> bool:
        """Whether the speed follows the scenario's speed profile."""
        return self._varying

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

    def _signals(self, n: int) -> Tuple[float, float, float, float]:
        """Curvature [1/m], lateral force [N], unit remnant, speed [m/s] of sample ``n``."""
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
            arrays = (signals.curvature, signals.lateral_force, signals.remnant_torque,
                      signals.speed)
            # keep this chunk and the one before: the first-order hold reads
            # the next sample, which may lie in the next chunk
            self._chunk_cache = {k: v for k, v in self._chunk_cache.items()
                                 if k[0] == scenario.name and k[1] == chunk - 1}
            self._chunk_cache[key] = arrays
        speed = float(arrays[3][offset]) if self._varying else self._vehicle.V_x
        return (float(arrays[0][offset]), float(arrays[1][offset]), float(arrays[2][offset]),
                speed)

    def _interval_system(self, n: int, speed: float, next_speed: float) -> StateSpace:
        """Return the discrete closed loop of interval ``n`` at its mean speed (varying speed).

        Discretized ``_SPEED_BLOCK`` intervals at a time (one batched matrix
        exponential), the block's speeds read ahead from the scenario.
        """
        block = n // _SPEED_BLOCK
        arrays = self._blocks.get(block)
        if arrays is None:
            first = block * _SPEED_BLOCK
            last = first + _SPEED_BLOCK
            if self._total is not None:
                last = min(last, max(self._total - 1, first + 1))
            values = [self._signals(k)[3] for k in range(first, last + 1)]
            middle = 0.5 * (np.array(values[:-1]) + np.array(values[1:]))
            basis = self._driver.hands_off_basis if self.config.hands_off else \
                self._driver.basis
            discrete = discretize(basis.system(middle), self.config.dt, CLOSED_INPUT_HOLD)
            arrays = (discrete.A, discrete.B, discrete.B_next)
            self._blocks = {block: arrays}
        k = n - block * _SPEED_BLOCK
        if k >= arrays[0].shape[0]:       # the last sample: its interval is never used
            k = arrays[0].shape[0] - 1
        template = self._stepper.system
        return dataclasses.replace(template, A=arrays[0][k], B=arrays[1][k],
                                   B_next=arrays[2][k])

    def _sensors(self, u, speed: float) -> Tuple[float, float, float]:
        """Yaw rate, heading error and lateral acceleration of the current state."""
        x = self._stepper.x
        if self._varying:
            A, B = self._driver.basis.matrices([speed])
            row_A, row_B = A[0, 0], B[0, 0]
        else:
            row_A, row_B = self._driver.row
        lateral_acceleration = float(row_A @ x + row_B @ np.asarray(u, float)) + speed * x[1]
        return float(x[1]), float(x[2]), lateral_acceleration

    # ------------------------------------------------------------------ stepping
    def _take_wheel(self, new: _Driver) -> None:
        """Give the wheel to ``new`` keeping the vehicle state."""
        old_system = self._stepper.system
        system = new.hands_off if self.config.hands_off else new.system
        if (system.A.shape == old_system.A.shape
                and tuple(system.state_names) == tuple(old_system.state_names)):
            self._stepper.replace_system(system)
        else:
            old_names = list(old_system.state_names)
            x_old = self._stepper.x
            x_new = np.zeros(system.A.shape[0])
            for i, name in enumerate(system.state_names):
                source = name if name in old_names else _STATE_ALIASES.get(name)
                if source in old_names:
                    x_new[i] = x_old[old_names.index(source)]
            self._stepper = DiscreteStepper(system, x_new)
        self._driver = new
        self._blocks = {}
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
        curvature, force, remnant, speed = self._signals(n)
        was_active = self.assist_active()
        assist = self._assist_value if was_active else 0.0
        std = self.config.remnant_std
        inputs = (curvature, force, std * remnant, assist)
        next_speed = speed
        if self._total is not None and n + 1 >= self._total:
            upcoming = inputs        # the last sample: nothing depends on the next state
        else:
            next_curvature, next_force, next_remnant, next_speed = self._signals(n + 1)
            upcoming = (next_curvature, next_force, std * next_remnant, assist)
        yaw_rate, heading, lateral_acceleration = self._sensors(inputs, speed)
        if self._varying:
            self._stepper.replace_system(self._interval_system(n, speed, next_speed))
        y = self._stepper.step(inputs, upcoming)
        self._n = n + 1
        if was_active and not self.assist_active():
            self.assist_expirations += 1
        values = [curvature, float(y[2]), float(y[0]), float(y[1]), speed, yaw_rate, heading,
                  lateral_acceleration]
        noise = self.config.noise
        if noise.any:
            scale = np.array([noise.curvature, noise.lateral_error, noise.torque,
                              noise.wheel_angle, noise.speed, noise.yaw_rate,
                              noise.heading_error, noise.lateral_acceleration])
            values = (np.array(values) + scale * self._noise_rng.standard_normal(8)).tolist()
        return Sample(n, t, values[0], values[1], values[2], values[3], assist, values[4],
                      values[5], values[6], values[7])

    # ------------------------------------------------------------------ ground truth
    def ground_truth(self) -> GroundTruth:
        """Return the parameters of the driver at the wheel now."""
        spec = self._driver.spec
        speed = self._vehicle.V_x
        if spec.model == 'salvucci-gray':
            return GroundTruth(self._driver.text, spec.model, (), (), (), (), speed,
                               self._since, self._vehicle.label, self._varying)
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
                           speed, self._since, self._vehicle.label, self._varying)

    # ------------------------------------------------------------------ run-time changes
    def reconfigure(self, **changes) -> None:
        """Change run-time fields (:data:`RUNTIME_FIELDS`) atomically.

        Everything is validated (new drivers built and checked for stability
        at the new speed) before anything changes; on ``ValueError`` the
        simulation is unchanged.

        - ``driver``: that driver takes the wheel now (vehicle state kept).
        - ``speed``: the systems are rebuilt at the new V_x (state kept); 0: the
          scenario's speed profile or the vehicle's default speed.
        - ``scenario``: the signals come from the new scenario from the next
          sample on (same seed, same chunk grid in time).
        - ``switch_time`` / ``switch_driver``: (re)arm the switch; the time
          must lie after the current simulated time.  A non-empty
          ``switch_driver`` is validated even while ``switch_time`` is 0.
        - ``remnant_std``, ``assist_timeout``: from the next sample on.
        - ``hands_off``: the human lets go of (or takes back) the wheel from the
          next sample on; the state carries over.
        """
        unknown = [k for k in changes if k not in RUNTIME_FIELDS]
        if unknown:
            raise ValueError(f'cannot change {", ".join(unknown)} at run time '
                             f'(changeable: {", ".join(RUNTIME_FIELDS)})')
        if not changes:
            return
        config = dataclasses.replace(self.config, **changes)
        self._validate_runtime(config)
        scenario = make_scenario(config.scenario)
        vehicle, speeds = self._speed_mode(config, scenario)
        varying = speeds is not None
        if vehicle == self._vehicle:
            vehicle = self._vehicle
        new_speed = vehicle is not self._vehicle or varying != self._varying
        lever = float(config.wind_lever_arm)

        # The driver at the wheel after the change.
        if 'driver' in changes:
            current = _build_driver(config.driver, vehicle, config.dt, 'driver', lever, speeds)
        elif new_speed:
            role = 'switch_driver' if self._switched else 'driver'
            current = _build_driver(self._driver.text, vehicle, config.dt, role, lever, speeds)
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
            switch = _build_driver(config.switch_driver, vehicle, config.dt, 'switch_driver',
                                   lever, speeds)
        else:
            switch = self._switch

        # Everything is valid: apply.
        hands = config.hands_off != self.config.hands_off
        self.config = config
        self._vehicle = vehicle
        self._varying = varying
        self._blocks = {}
        self._scenario = scenario
        if current is not None:
            self._take_wheel(current)
        elif hands:
            self._stepper.replace_system(self._driver.hands_off if config.hands_off
                                         else self._driver.system)
        self._switch = switch
        if rearm:
            self._switched = False
            self._switched_at = None
