"""Speed as a signal: the model at the measured speed, sample by sample (frozen-speed LPV).

Every real drive changes speed, and the model's matrices depend on it: the
single-track vehicle through ``1/V_x`` and ``V_x`` (Eq. 2-9, 2-10), the heading
error's kinematics ``psi_L' = r - V_x rho``, the lateral error ``e' = V_y +
V_x psi_L``, the driver through ``K_c / V_x`` (Eq. 2-17) and ``G = K_r V_x +
K_t`` (Eq. A-11).  Here the model is *frozen-speed linear parameter-varying*:
over each sample interval ``[t_k, t_k+1]`` the matrices of ``docs/model.md``
are those at the interval's mean speed ``(V_k + V_k+1) / 2`` (the average of
a speed that changes linearly between the samples), in the same state
coordinates as at constant speed, and the interval is discretized exactly
(:func:`steer_model.simulate.discretize`, the same holds).  At a constant
speed this is the time-invariant model exactly.

Every matrix of the model is *affine in* ``(V_x, 1/V_x)``: each entry is
``a + b V_x + c / V_x`` (the driver's ``G K_c / V_x = K_r K_c + K_t K_c / V_x``
too).  :func:`speed_basis` finds ``a, b, c`` from three speeds and checks the
decomposition at a fourth, so the continuous matrices at thousands of speeds
cost one multiply-add each; the discretization is then one batched matrix
exponential over the distinct speeds.

Why not scipy: ``scipy.signal`` simulates time-invariant systems only; a
time-varying simulation is a loop over samples, compiled here with numba
(:func:`lsim_varying`).
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Optional, Tuple

import numba
import numpy as np

from .parameters import VehicleParameters
from .simulate import discretize
from .statespace import StateSpace

__all__ = [
    'DEFAULT_MIN_SPEED',
    'check_speed',
    'interval_speeds',
    'is_constant_speed',
    'SpeedBasis',
    'speed_basis',
    'VaryingSystem',
    'discretize_varying',
    'GRID_SPACING',
    'GridSystem',
    'speed_grid',
    'grid_discretize',
    'grid_lsim',
    'grid_sum_squared_error',
    'lsim_varying',
]

#: Slowest speed [m/s] at which the single-track model is used.  Its slip
#: angles divide by V_x: near standstill the model (and the driver's K_c /
#: V_x) fails, so samples slower than this are excluded from fits and the
#: model is evaluated at this speed there (see the estimator's diagnostics).
DEFAULT_MIN_SPEED = 5.0


def check_speed(speed, n: Optional[int] = None, name: str = 'speed') -> np.ndarray:
    """Return ``speed`` as a float array of shape (n,), refusing bad values.

    Raises
    ------
    ValueError
        Not one-dimensional, of another length than ``n``, NaN or infinite,
        or not positive (naming the first bad sample).
    """
    values = np.asarray(speed, dtype=float)
    if values.ndim == 0 and n is not None:
        values = np.full(n, float(values))
    if values.ndim != 1:
        raise ValueError(f'{name} must be one-dimensional, got shape {values.shape}')
    if n is not None and values.size != n:
        raise ValueError(f'{name} has {values.size} samples, expected {n}')
    bad = ~np.isfinite(values)
    if np.any(bad):
        first = int(np.argmax(bad))
        raise ValueError(f'{name} is {values[first]} at sample {first}: NaN or infinite speeds '
                         'are not allowed')
    if np.any(values <= 0):
        first = int(np.argmax(values <= 0))
        raise ValueError(f'{name} is {values[first]:g} m/s at sample {first}: the speed must be '
                         'positive (the single-track model divides by it; reversing is not '
                         'modelled)')
    return values


def interval_speeds(speed: np.ndarray) -> np.ndarray:
    """Mean speed of each sample interval, ``(V_k + V_k+1) / 2``, shape (N - 1,)."""
    speed = np.asarray(speed, dtype=float)
    return 0.5 * (speed[:-1] + speed[1:])


def is_constant_speed(speed) -> bool:
    """Whether every sample of ``speed`` is the same value (exactly)."""
    speed = np.asarray(speed, dtype=float)
    return bool(speed.size == 0 or np.all(speed == speed.flat[0]))


@dataclasses.dataclass(frozen=True)
class SpeedBasis:
    """Continuous matrices affine in ``(V, 1/V)``: ``M(V) = M0 + V M1 + M2 / V``.

    Attributes
    ----------
    A, B : tuple of ndarray
        ``(M0, M1, M2)`` of the state and input matrices.
    template : StateSpace
        The system at the first basis speed (``C``, ``D`` and the names, which
        must not depend on the speed).
    """

    A: Tuple[np.ndarray, np.ndarray, np.ndarray]
    B: Tuple[np.ndarray, np.ndarray, np.ndarray]
    template: StateSpace

    def matrices(self, speeds) -> Tuple[np.ndarray, np.ndarray]:
        """Continuous ``A``, ``B`` at each speed, shapes ``(K,) + A.shape``, ``(K,) + B.shape``."""
        v = np.asarray(speeds, dtype=float).reshape((-1,) + (1,) * self.A[0].ndim)
        A = self.A[0] + v * self.A[1] + self.A[2] / v
        v = v.reshape((-1,) + (1,) * self.B[0].ndim)
        B = self.B[0] + v * self.B[1] + self.B[2] / v
        return A, B

    def system(self, speeds) -> StateSpace:
        """Return the continuous system at each speed, batched over the speeds."""
        A, B = self.matrices(speeds)
        return dataclasses.replace(self.template, A=A, B=B)


def speed_basis(build: Callable[[VehicleParameters], StateSpace],
                vehicle: Optional[VehicleParameters] = None,
                speeds: Tuple[float, float, float] = (10.0, 20.0, 40.0)) -> SpeedBasis:
    """Decompose a model's matrices into ``M0 + V M1 + M2 / V`` (module docstring).

    Parameters
    ----------
    build : callable
        ``build(vehicle) -> StateSpace`` (continuous; a batch is allowed).
    vehicle : VehicleParameters, optional
        Every field but ``V_x`` is used.
    speeds : three floats
        Basis speeds [m/s]; a fourth, 17.3 m/s, checks the decomposition.

    Raises
    ------
    ValueError
        When the model is not affine in ``(V, 1/V)`` (relative mismatch
        above 1e-9 at the check speed), or ``C``/``D`` depend on the speed.
    """
    vehicle = vehicle or VehicleParameters()
    systems = [build(vehicle.replace(V_x=float(v))) for v in speeds]
    basis = np.array([[1.0, v, 1.0 / v] for v in speeds])
    inverse = np.linalg.inv(basis)

    def solve(arrays):
        stacked = np.stack(arrays)                      # (3, ...)
        coefficients = np.tensordot(inverse, stacked, axes=(1, 0))
        return tuple(np.ascontiguousarray(c) for c in coefficients)

    A = solve([s.A for s in systems])
    B = solve([s.B for s in systems])
    result = SpeedBasis(A, B, systems[0])
    check = 17.3
    reference = build(vehicle.replace(V_x=check))
    A_check, B_check = (m[0] for m in result.matrices([check]))
    for name, got, want in (('A', A_check, reference.A), ('B', B_check, reference.B)):
        scale = max(float(np.max(np.abs(want))), 1e-300)
        if float(np.max(np.abs(got - want))) > 1e-9 * scale:
            raise ValueError(f'the model\'s {name} matrix is not affine in (V_x, 1/V_x); '
                             'frozen-speed LPV needs the matrices at each speed')
    for name in ('C', 'D'):
        if not np.array_equal(getattr(reference, name), getattr(systems[0], name)):
            raise ValueError(f'the model\'s {name} matrix depends on the speed')
    return result


@dataclasses.dataclass
class VaryingSystem:
    """A discrete system whose matrices change from sample interval to interval.

    Interval ``k`` (from sample ``k`` to ``k + 1``) uses the matrices
    ``A[index[k]]``, ``B[index[k]]``, ``B_next[index[k]]``:
    ``x[k+1] = A x[k] + B u[k] + B_next u[k+1]``; ``y[k] = C x[k] + D u[k]``.

    Attributes
    ----------
    A : ndarray, shape (K, n, n)
    B, B_next : ndarray, shape (K, n, m)
        ``B_next`` zero for zero-order-hold inputs.
    index : ndarray of int, shape (N - 1,)
        Which of the ``K`` distinct matrices each interval uses.
    speeds : ndarray, shape (K,)
        The interval speeds [m/s] of the ``K`` matrices.
    C : ndarray, shape (p, n)
    D : ndarray, shape (p, m)
    dt : float
    state_names, input_names, output_names : tuple of str
    hold : tuple of str
    """

    A: np.ndarray
    B: np.ndarray
    B_next: np.ndarray
    index: np.ndarray
    speeds: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float
    state_names: Tuple[str, ...] = ()
    input_names: Tuple[str, ...] = ()
    output_names: Tuple[str, ...] = ()
    hold: Tuple[str, ...] = ()

    @property
    def n_samples(self) -> int:
        """Number of samples the system is defined over (intervals + 1)."""
        return int(self.index.size) + 1


def discretize_varying(basis: SpeedBasis, speed, dt: float, hold='zoh') -> VaryingSystem:
    """Frozen-speed discretization over a speed signal (module docstring).

    Parameters
    ----------
    basis : SpeedBasis
        The model (:func:`speed_basis`); unbatched.
    speed : array_like, shape (N,)
        Speed at each sample [m/s], positive.
    dt : float
        Sample time [s].
    hold : {'zoh', 'foh'} or sequence of them
        As :func:`steer_model.simulate.discretize`.
    """
    speed = check_speed(speed)
    if speed.size < 1:
        raise ValueError('the speed signal is empty')
    if basis.A[0].ndim != 2:
        raise ValueError('discretize_varying takes an unbatched model')
    midpoints = interval_speeds(speed) if speed.size > 1 else speed[:1]
    distinct, index = np.unique(midpoints, return_inverse=True)
    discrete = discretize(basis.system(distinct), dt, hold)
    B_next = (np.zeros_like(discrete.B) if discrete.B_next is None
              else np.ascontiguousarray(discrete.B_next))
    template = basis.template
    return VaryingSystem(np.ascontiguousarray(discrete.A), np.ascontiguousarray(discrete.B),
                         B_next, np.ascontiguousarray(index[:speed.size - 1], dtype=np.int64),
                         distinct, np.ascontiguousarray(template.C, dtype=float),
                         np.ascontiguousarray(template.D, dtype=float), float(dt),
                         template.state_names, template.input_names, template.output_names,
                         discrete.hold)


@numba.njit(cache=True)
def _lsim_varying_kernel(A, B, B_next, index, C, D, u, x0, y, states):  # pragma: no cover
    # x[k+1] = A[j] x[k] + B[j] u[k] + B_next[j] u[k+1], j = index[k]; y[k] = C x[k] + D u[k].
    n = A.shape[1]
    m = B.shape[2]
    p = C.shape[0]
    N = u.shape[0]
    keep = states.shape[0] == N
    x = x0.copy()
    xn = np.empty(n)
    for k in range(N):
        for o in range(p):
            acc = 0.0
            for i in range(n):
                acc += C[o, i] * x[i]
            for i in range(m):
                acc += D[o, i] * u[k, i]
            y[k, o] = acc
        if keep:
            for i in range(n):
                states[k, i] = x[i]
        if k + 1 < N:
            j = index[k]
            for r in range(n):
                acc = 0.0
                for i in range(n):
                    acc += A[j, r, i] * x[i]
                for i in range(m):
                    acc += B[j, r, i] * u[k, i] + B_next[j, r, i] * u[k + 1, i]
                xn[r] = acc
            for r in range(n):
                x[r] = xn[r]


def lsim_varying(system: VaryingSystem, inputs, x0=None, return_states: bool = False):
    """Simulate a :class:`VaryingSystem` (one member).

    Parameters
    ----------
    system : VaryingSystem
    inputs : array_like, shape (N, m)
        ``N`` must be the system's :attr:`~VaryingSystem.n_samples`.
    x0 : array_like, shape (n,), optional
        Initial state (default zero).
    return_states : bool
        Also return the states.

    Returns
    -------
    y : ndarray, shape (N, p)
    states : ndarray, shape (N, n)
        Only with ``return_states``.
    """
    u = np.ascontiguousarray(inputs, dtype=float)
    n = system.A.shape[1]
    m = system.B.shape[2]
    if u.ndim != 2 or u.shape[1] != m:
        raise ValueError(f'inputs must have shape (N, {m}), got {u.shape}')
    if u.shape[0] != system.n_samples:
        raise ValueError(f'{u.shape[0]} input samples for a system of {system.n_samples} '
                         'samples (one speed per sample)')
    x = np.zeros(n) if x0 is None else np.ascontiguousarray(x0, dtype=float).reshape(n)
    y = np.empty((u.shape[0], system.C.shape[0]))
    states = np.empty((u.shape[0] if return_states else 0, n))
    _lsim_varying_kernel(system.A, system.B, system.B_next, system.index, system.C, system.D,
                         u, x, y, states)
    return (y, states) if return_states else y


# --------------------------------------------------------------- a batch on a speed grid

#: Default spacing [m/s] of :func:`grid_discretize`'s speed grid.
GRID_SPACING = 0.25


@dataclasses.dataclass(frozen=True)
class GridSystem:
    """A batch of discrete systems on a speed grid, interpolated sample by sample.

    For a *population* of parameter sets (the thesis method's genetic
    algorithm) one matrix exponential per member and sample would be too
    many; the members are discretized at a few grid speeds instead, and each
    interval's matrices are the quadratic (three-point Lagrange)
    interpolation at its midpoint speed.  The discrete matrices are smooth in
    the speed (affine in ``V`` and ``1/V`` before the exponential): measured
    on the thesis's identification structure at 10 to 30 m/s, 100 Hz, the
    simulated outputs are within 1e-5 of the frozen-speed ones on a 0.5 m/s
    grid (linear interpolation: 2e-3).

    Attributes
    ----------
    A, B : ndarray, shapes (P, G, n, n), (P, G, n, m)
        Zero-order-hold matrices of each member at each grid speed.
    C, D : ndarray, shapes (p, n), (p, m)
        Output matrices (speed-independent, shared).
    first : ndarray of int, shape (N - 1,)
        First of the three grid speeds of each interval.
    weights : ndarray, shape (N - 1, 3)
        Their Lagrange weights at the interval's speed.
    grid : ndarray, shape (G,)
        The grid speeds [m/s].
    dt : float
        Sample time [s].
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    first: np.ndarray
    weights: np.ndarray
    grid: np.ndarray
    dt: float

    @property
    def n_members(self) -> int:
        """Return the number of parameter sets in the batch."""
        return self.A.shape[0]


def speed_grid(speed, spacing: float = GRID_SPACING) -> np.ndarray:
    """Grid speeds over a speed signal's range, at most ``spacing`` apart, at least 3 [m/s]."""
    speed = check_speed(speed)
    low, high = float(np.min(speed)), float(np.max(speed))
    count = max(3, int(np.ceil((high - low) / spacing - 1e-9)) + 1)
    if high - low < 1e-9:
        low, high = low - spacing, low + spacing
    return np.linspace(low, high, count)


def grid_discretize(build: Callable[[VehicleParameters], StateSpace],
                    vehicle: VehicleParameters, speed, dt: float,
                    spacing: float = GRID_SPACING) -> GridSystem:
    """Discretize a batch at the grid speeds of a speed signal (zero-order hold).

    Parameters
    ----------
    build : callable
        ``build(vehicle)`` returns the continuous batch (``A`` of shape
        (P, n, n)) at ``vehicle.V_x``.
    vehicle : VehicleParameters
        The car (its ``V_x`` is replaced by each grid speed).
    speed : array_like, shape (N,)
        Speed at each sample [m/s], positive.
    dt : float
        Sample time [s].
    spacing : float
        Largest distance between grid speeds [m/s].
    """
    speed = check_speed(speed)
    grid = speed_grid(speed, spacing)
    systems = [discretize(build(vehicle.replace(V_x=float(v))), dt) for v in grid]
    A = np.stack([np.asarray(s.A, dtype=float).reshape((-1,) + s.A.shape[-2:])
                  for s in systems], axis=1)
    B = np.stack([np.asarray(s.B, dtype=float).reshape((-1,) + s.B.shape[-2:])
                  for s in systems], axis=1)
    middle = interval_speeds(speed) if speed.size > 1 else speed[:0]
    step = grid[1] - grid[0]
    nearest = np.clip(np.rint((middle - grid[0]) / step).astype(np.int64), 1, grid.size - 2)
    first = nearest - 1
    s = (middle - grid[nearest]) / step               # in [-1/2, 1/2] inside the grid
    weights = np.column_stack([0.5 * s * (s - 1.0), 1.0 - s * s, 0.5 * s * (s + 1.0)])
    template = systems[0]
    return GridSystem(np.ascontiguousarray(A), np.ascontiguousarray(B),
                      np.ascontiguousarray(template.C, dtype=float),
                      np.ascontiguousarray(template.D, dtype=float),
                      np.ascontiguousarray(first), np.ascontiguousarray(weights), grid,
                      float(dt))


@numba.njit(parallel=True, cache=True)
def _grid_kernel(A, B, C, D, first, lagrange, u, x0, y, targets, weights,
                 sse):  # pragma: no cover - compiled
    # x[k+1] = A_k x[k] + B_k u[k], y[k] = C x[k] + D u[k], with A_k, B_k the Lagrange
    # interpolation of grid speeds first[k] .. first[k] + 2; members in parallel.
    # u (Pu, N, m) with Pu 1 (shared) or P; y (P, N, p) when stored; sse (P, p) when scored.
    P, _, n, _ = A.shape
    m = B.shape[3]
    p = C.shape[0]
    N = u.shape[1]
    store = y.shape[1] == N
    score = targets.shape[0] == N
    stride = 0 if u.shape[0] == 1 else 1
    for b in numba.prange(P):
        x = x0[b].copy()
        xn = np.empty(n)
        ub = b * stride
        for o in range(p):
            sse[b, o] = 0.0
        for k in range(N):
            for o in range(p):
                acc = 0.0
                for j in range(n):
                    acc += C[o, j] * x[j]
                for i in range(m):
                    acc += D[o, i] * u[ub, k, i]
                if store:
                    y[b, k, o] = acc
                if score:
                    d = acc - targets[k, o]
                    sse[b, o] += weights[k] * d * d
            if k == N - 1:
                break
            g = first[k]
            w0 = lagrange[k, 0]
            w1 = lagrange[k, 1]
            w2 = lagrange[k, 2]
            for r in range(n):
                acc = 0.0
                for j in range(n):
                    acc += (w0 * A[b, g, r, j] + w1 * A[b, g + 1, r, j]
                            + w2 * A[b, g + 2, r, j]) * x[j]
                for i in range(m):
                    acc += (w0 * B[b, g, r, i] + w1 * B[b, g + 1, r, i]
                            + w2 * B[b, g + 2, r, i]) * u[ub, k, i]
                xn[r] = acc
            for r in range(n):
                x[r] = xn[r]


def _grid_run(system: GridSystem, inputs, x0, store: bool, targets=None, weights=None):
    P, _, n, _ = system.A.shape
    p = system.C.shape[0]
    u = np.asarray(inputs, dtype=float)
    u3 = np.ascontiguousarray(u[None] if u.ndim == 2 else u.reshape((-1,) + u.shape[-2:]))
    if u3.shape[0] not in (1, P) or u3.shape[2] != system.B.shape[3]:
        raise ValueError(f'inputs of shape {u.shape} do not match the batch of {P} members '
                         f'with {system.B.shape[3]} inputs')
    N = u3.shape[1]
    if system.first.size != max(N - 1, 0):
        raise ValueError(f'the inputs have {N} samples and the speed {system.first.size + 1}')
    x0a = np.zeros((P, n)) if x0 is None else np.ascontiguousarray(
        np.broadcast_to(np.asarray(x0, dtype=float), (P, n)))
    if targets is None:
        targets_a, weights_a = np.empty((0, p)), np.empty(0)
    else:
        targets_a = np.ascontiguousarray(targets, dtype=float)
        weights_a = np.ones(N) if weights is None else np.ascontiguousarray(weights, float)
    y = np.empty((P, N if store else 0, p))
    sse = np.empty((P, p))
    with np.errstate(all='ignore'):
        _grid_kernel(system.A, system.B, system.C, system.D, system.first, system.weights,
                     u3, x0a, y, targets_a, weights_a, sse)
    return y, sse


def grid_lsim(system: GridSystem, inputs, x0=None) -> np.ndarray:
    """Simulate a :class:`GridSystem` batch, shape (P, N, p) (as :func:`simulate.lsim`)."""
    return _grid_run(system, inputs, x0, store=True)[0]


def grid_sum_squared_error(system: GridSystem, inputs, targets, weights=None,
                           x0=None) -> np.ndarray:
    """Return the weighted sum of squared output errors of a batch, shape (P, p)."""
    return _grid_run(system, inputs, x0, store=False, targets=targets, weights=weights)[1]
