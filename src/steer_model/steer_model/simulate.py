"""Exact zero-order-hold discretization and batched simulation.

The estimator simulates the model tens of thousands of times per fit, so the
time loop is compiled with numba (the loop is inherently sequential in time;
numpy can only vectorize it over the population, which leaves a Python loop of
one iteration per sample).  The compiled kernel runs the members of a batch
in parallel threads, a batch of fewer than :data:`SERIAL_BATCH` members in the
calling thread.  Results do not depend on the number of threads.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import numba
import numpy as np

from ._kernels import KERNELS, SERIAL_KERNELS, STRUCTURED_KERNELS
from .parameters import VehicleParameters
from .statespace import StateSpace, build_system

__all__ = [
    'HOLDS',
    'discretize',
    'next_samples',
    'lsim',
    'sum_squared_error',
    'simulate',
    'DiscreteStepper',
]


#: Batches smaller than this run in the calling thread (the ``_serial`` kernels): a
#: Levenberg-Marquardt evaluation simulates one to three members, for which
#: waking numba's threads costs more than they gain -- on a busy machine tens
#: of times more (measured, 6,000 samples of the 8-state regressor filters, one
#: member: 0.34 ms in the calling thread, 10 ms through the thread pool with
#: the two cores shared by other jobs).
SERIAL_BATCH = 4

#: Input holds of :func:`discretize`.
HOLDS = ('zoh', 'foh')


def _hold_per_input(hold, n_inputs: int) -> tuple:
    """Normalize ``hold`` (one name, or one per input) to a tuple of names."""
    holds = (hold,) * n_inputs if isinstance(hold, str) else tuple(hold)
    if len(holds) != n_inputs:
        raise ValueError(f'hold must be one of {HOLDS} or a sequence of {n_inputs} of them, '
                         f'got {hold!r}')
    for name in holds:
        if name not in HOLDS:
            raise ValueError(f'unknown hold {name!r}: expected one of {", ".join(HOLDS)}')
    return holds


def discretize(system: StateSpace, dt: float, hold='zoh') -> StateSpace:
    """Exact discretization of a (batch of) continuous system(s).

    Zero-order hold (ZOH, every input constant over a sample interval):
    ``[[Ad, Bd], [0, I]] = expm([[A, B], [0, 0]] dt)``.

    First-order hold (FOH, the input interpolated linearly between samples,
    the ``lsim`` of MATLAB and scipy for smooth signals): with
    ``M = [[A dt, B dt, 0], [0, 0, I], [0, 0, 0]]`` and ``expm(M) = [[Ad,
    G1, G2], ...]``, ``x[k+1] = Ad x[k] + (G1 - G2) u[k] + G2 u[k+1]``
    (Franklin, Powell & Workman, *Digital Control of Dynamic Systems*,
    section 6.3.2).  Continuous signals (road curvature, lateral error,
    wheel angle) sampled at a rate well above their bandwidth are exact to
    second order in ``dt`` with FOH and to first order with ZOH; a
    sampled command (an assist torque) is held, ZOH.

    Batched over the leading axes of ``system.A``.

    Parameters
    ----------
    system : StateSpace
        Continuous-time system (``dt is None``).
    dt : float
        Sample time [s], positive.
    hold : {'zoh', 'foh'} or sequence of them
        One hold for every input, or one per input.

    Returns
    -------
    StateSpace
        ``dt`` set; with any FOH input ``B_next`` holds the matrix of the
        next sample (zero columns for ZOH inputs) and ``hold`` the holds.
    """
    if system.dt is not None:
        raise ValueError('system is already discrete')
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f'sample time must be positive, got {dt!r}')
    A, B = system.A, system.B
    n, m = A.shape[-1], B.shape[-1]
    holds = _hold_per_input(hold, m)
    first_order = [i for i, name in enumerate(holds) if name == 'foh']
    f = len(first_order)
    batch = A.shape[:-2]
    M = np.zeros(batch + (n + m + f, n + m + f))
    M[..., :n, :n] = A * dt
    M[..., :n, n:n + m] = B * dt
    for j, i in enumerate(first_order):
        M[..., n + i, n + m + j] = 1.0
    E = _expm_batched(M)
    Ad = np.ascontiguousarray(E[..., :n, :n])
    Bd = np.array(E[..., :n, n:n + m])
    if not f:
        return dataclasses.replace(system, A=Ad, B=np.ascontiguousarray(Bd), dt=float(dt),
                                   B_next=None, hold=())
    ramp = E[..., :n, n + m:]
    B_next = np.zeros_like(Bd)
    B_next[..., first_order] = ramp
    Bd[..., first_order] -= ramp
    return dataclasses.replace(system, A=Ad, B=np.ascontiguousarray(Bd),
                               B_next=np.ascontiguousarray(B_next), dt=float(dt), hold=holds)


def _first_order_columns(system: StateSpace) -> list:
    """Return the indices of the inputs with a first-order hold."""
    return [i for i, name in enumerate(system.hold) if name == 'foh']


def next_samples(inputs: np.ndarray) -> np.ndarray:
    """Return the inputs shifted by one sample, ``u[k+1]`` (the last one repeated), (..., N, m).

    The last row only affects the state after the last sample, which no
    output depends on.
    """
    inputs = np.asarray(inputs, dtype=float)
    return np.concatenate([inputs[..., 1:, :], inputs[..., -1:, :]], axis=-2)


def _expm_batched(M: np.ndarray) -> np.ndarray:
    """Matrix exponential of a stack of small matrices, ``(..., k, k)``.

    Written here because ``scipy.linalg.expm`` treats a stack one matrix at a
    time (about 0.8 ms per 10 x 10 matrix, 160 ms for a population of 200,
    more than the simulation itself).  This is the classic scaling and
    squaring with a degree-18 Taylor polynomial, all in batched matmuls:
    every member is scaled by its own ``2**-s`` so that its 1-norm is at most 1/2,
    which bounds the truncation error by ``0.5**19 / 19! < 1e-17``; then
    squared ``s`` times.  ``scipy.linalg.expm`` is the reference in the tests.
    """
    norms = np.abs(M).sum(axis=-2).max(axis=-1)
    with np.errstate(divide='ignore', invalid='ignore'):
        squarings = np.where(norms > 0.5, np.ceil(np.log2(norms / 0.5)), 0.0)
    squarings = np.nan_to_num(squarings, nan=0.0, posinf=0.0).astype(int)
    X = M / (2.0 ** squarings)[..., None, None]
    identity = np.broadcast_to(np.eye(M.shape[-1]), M.shape)
    # Horner evaluation of sum_{j=0}^{18} X^j / j!.
    E = identity + X / 18.0
    for j in range(17, 0, -1):
        E = identity + (X @ E) / j
    # Square each member its own number of times, so that a member's result
    # does not depend on the rest of the batch.
    for level in range(int(squarings.max(initial=0))):
        E = np.where((squarings > level)[..., None, None], E @ E, E)
    return E


@numba.njit(parallel=True, cache=True)
def _lsim_kernel(Ad, Bd, C, D, u, x0, y, targets, weights, sse,
                 chunk):  # pragma: no cover - compiled
    # Generic fallback for shapes without an unrolled kernel (_kernelgen).
    # Layout "batch last": Ad (n, n, P), Bd (n, m, P), u (Pu, N, m) with Pu 1
    # (shared input) or P, x0 (n, P).  The batch is the innermost, contiguous
    # axis so that the compiler vectorizes across candidates; the batch is
    # cut into chunks that run in parallel threads.
    # Outputs go to y (N, p, P) when y has N rows; when targets has N rows,
    # sum_k weights[k] (y[k] - targets[k])**2 is accumulated in sse (p, P).
    n_states = Ad.shape[0]
    n_inputs = Bd.shape[1]
    n_batch = Ad.shape[2]
    n_outputs = C.shape[0]
    n_steps = u.shape[1]
    store = y.shape[0] == n_steps
    score = targets.shape[0] == n_steps
    input_stride = 0 if u.shape[0] == 1 else 1
    n_chunks = (n_batch + chunk - 1) // chunk
    for c in numba.prange(n_chunks):
        lo = c * chunk
        hi = min(n_batch, lo + chunk)
        width = hi - lo
        x = np.empty((n_states, width))
        xn = np.empty((n_states, width))
        out = np.empty(width)
        for r in range(n_states):
            for b in range(width):
                x[r, b] = x0[r, lo + b]
        for o in range(n_outputs):
            for b in range(width):
                sse[o, lo + b] = 0.0
        for k in range(n_steps):
            for o in range(n_outputs):
                for b in range(width):
                    out[b] = 0.0
                for j in range(n_states):
                    cj = C[o, j]
                    if cj != 0.0:
                        for b in range(width):
                            out[b] += cj * x[j, b]
                for i in range(n_inputs):
                    di = D[o, i]
                    if di != 0.0:
                        for b in range(width):
                            out[b] += di * u[(lo + b) * input_stride, k, i]
                if store:
                    for b in range(width):
                        y[k, o, lo + b] = out[b]
                if score:
                    w = weights[k]
                    t = targets[k, o]
                    for b in range(width):
                        d = out[b] - t
                        sse[o, lo + b] += w * d * d
            for r in range(n_states):
                for b in range(width):
                    xn[r, b] = 0.0
                for j in range(n_states):
                    for b in range(width):
                        xn[r, b] += Ad[r, j, lo + b] * x[j, b]
                for i in range(n_inputs):
                    for b in range(width):
                        xn[r, b] += Bd[r, i, lo + b] * u[(lo + b) * input_stride, k, i]
            for r in range(n_states):
                for b in range(width):
                    x[r, b] = xn[r, b]


_ZERO_MASKS: dict = {}


def _structured_kernel(Ad, Bd, C, D, serial: bool):
    """Return the kernel of a sparsity pattern the system has (``_kernelgen.STRUCTURED``), or None.

    The system qualifies when every member is exactly zero outside the
    pattern (a non-finite member does not); the kernel then gives the dense
    kernel's outputs with the zero terms left out.
    """
    shape = (Ad.shape[-1], Bd.shape[-1], C.shape[0])
    entry = STRUCTURED_KERNELS.get(shape)
    if entry is None:
        return None
    pattern, parallel_kernel, serial_kernel = entry
    zeros = _ZERO_MASKS.get(shape)
    if zeros is None:
        zeros = _ZERO_MASKS[shape] = tuple(
            np.array([[c == '0' for c in row] for row in pattern[key]]) for key in 'ABCD')
    zero_A, zero_B, zero_C, zero_D = zeros
    if not (np.all(Ad[:, zero_A] == 0.0) and np.all(Bd[:, zero_B] == 0.0)
            and np.all(C[zero_C] == 0.0) and np.all(D[zero_D] == 0.0)):
        return None
    return serial_kernel if serial else parallel_kernel


def _run_kernel(system: StateSpace, inputs, x0, store: bool, targets=None, weights=None):
    """Check shapes, convert to the kernel's layout and run it."""
    if system.dt is None:
        raise ValueError('simulation needs a discrete system; call discretize() first')
    batch = system.A.shape[:-2]
    n = system.A.shape[-1]
    m = system.B.shape[-1]
    p = system.C.shape[0]
    u = np.asarray(inputs, dtype=float)
    if u.ndim < 2 or u.shape[-1] != m:
        raise ValueError(f'inputs must have shape (N, {m}) (inputs '
                         f'{", ".join(system.input_names)}); got {u.shape}')
    B = system.B
    D = np.asarray(system.D, dtype=float)
    first_order = _first_order_columns(system) if system.B_next is not None else []
    if first_order:
        # First-order hold: the kernel sees [u[k], u[k+1] of the FOH inputs]
        # as inputs, with matrix [B, B_next of those columns].
        B = np.concatenate([B, system.B_next[..., first_order]], axis=-1)
        # [u, next_samples(u)[..., first_order]], built in place (one copy of the inputs)
        held = np.empty(u.shape[:-1] + (m + len(first_order),))
        held[..., :m] = u
        held[..., :-1, m:] = u[..., 1:, first_order]
        held[..., -1:, m:] = u[..., -1:, first_order]
        u = held
        D = np.concatenate([D, np.zeros((D.shape[0], len(first_order)))], axis=1)
        m = B.shape[-1]
    Ad = np.ascontiguousarray(system.A.reshape((-1, n, n)), dtype=float)
    Bd = np.ascontiguousarray(B.reshape((-1, n, m)), dtype=float)
    n_batch = Ad.shape[0]
    if u.ndim == 2:
        u3 = u[None]
    else:
        if u.shape[:-2] != batch:
            raise ValueError(f'inputs of shape {u.shape} do not match the batch {batch}')
        u3 = u.reshape((n_batch,) + u.shape[-2:])
    u3 = np.ascontiguousarray(u3)
    n_steps = u3.shape[1]
    if x0 is None:
        x0a = np.zeros((n_batch, n))
    else:
        x0a = np.ascontiguousarray(
            np.broadcast_to(np.asarray(x0, float), batch + (n,)).reshape((n_batch, n)))
    C = np.ascontiguousarray(system.C, dtype=float)
    D = np.ascontiguousarray(D)
    if targets is None:
        targets_a = np.empty((0, p))
        weights_a = np.empty(0)
    else:
        targets_a = np.ascontiguousarray(targets, dtype=float)
        if targets_a.shape != (n_steps, p):
            raise ValueError(f'targets must have shape ({n_steps}, {p}), got {targets_a.shape}')
        weights_a = (np.ones(n_steps) if weights is None
                     else np.ascontiguousarray(weights, dtype=float))
        if weights_a.shape != (n_steps,):
            raise ValueError(f'weights must have shape ({n_steps},), got {weights_a.shape}')
    serial = n_batch < SERIAL_BATCH
    kernel = _structured_kernel(Ad, Bd, C, D, serial)
    if kernel is None:
        kernel = KERNELS.get((n, m, p))
        if kernel is not None and serial:
            kernel = SERIAL_KERNELS[(n, m, p)]
    with np.errstate(all='ignore'):
        if kernel is not None:
            y = np.empty((n_batch, n_steps if store else 0, p))
            sse = np.empty((n_batch, p))
            kernel(Ad, Bd, C, D, u3, x0a, y, targets_a, weights_a, sse)
        else:
            y_t = np.empty((n_steps if store else 0, p, n_batch))
            sse_t = np.empty((p, n_batch))
            chunk = max(1, -(-n_batch // numba.get_num_threads()))
            _lsim_kernel(np.ascontiguousarray(np.moveaxis(Ad, 0, -1)),
                         np.ascontiguousarray(np.moveaxis(Bd, 0, -1)), C, D, u3,
                         np.ascontiguousarray(x0a.T), y_t, targets_a, weights_a, sse_t, chunk)
            y = np.moveaxis(y_t, -1, 0)
            sse = sse_t.T
    return batch, y, sse


def lsim(system: StateSpace, inputs, x0=None) -> np.ndarray:
    """Simulate a (batch of) discrete system(s) with sampled inputs.

    Parameters
    ----------
    system : StateSpace
        Discrete system (from :func:`discretize`), batch shape ``S``.
    inputs : array_like, shape (N, m) or S + (N, m)
        Input samples, held as ``system.hold`` says (constant over each
        sample interval, or interpolated linearly to the next sample).  A
        2-D array is shared by every member of the batch.
    x0 : array_like, shape S + (n,), optional
        Initial states (default zero).

    Returns
    -------
    ndarray, shape S + (N, p)
        ``y[k] = C x[k] + D u[k]``.  Unstable members may overflow to
        ``inf``/``nan``; callers decide how to treat them.
    """
    batch, y, _ = _run_kernel(system, inputs, x0, store=True)
    return y.reshape(batch + y.shape[1:])


def sum_squared_error(system: StateSpace, inputs, targets, weights=None,
                      x0=None) -> np.ndarray:
    """Simulate and return the weighted sum of squared output errors.

    Faster than :func:`lsim` followed by a reduction: the outputs are never
    stored.  Used for the genetic algorithm's fitness (thesis Eq. 3-1).

    Parameters
    ----------
    system : StateSpace
        Discrete system, batch shape ``S``.
    inputs : array_like, shape (N, m)
    targets : array_like, shape (N, p)
        Measured outputs.
    weights : array_like, shape (N,), optional
        Per-sample weights (e.g. 0 to leave samples out), default 1.

    Returns
    -------
    ndarray, shape S + (p,)
        ``sum_k w_k (y_k - target_k)**2`` per output; ``inf``/``nan`` for
        members that diverge.
    """
    batch, _, sse = _run_kernel(system, inputs, x0, store=False, targets=targets,
                                weights=weights)
    return sse.reshape(batch + sse.shape[1:])


def simulate(params, inputs, dt: float, model: str = 'full', structure: str = 'ident',
             vehicle: Optional[VehicleParameters] = None, x0=None,
             validate: bool = True, hold='zoh', **kwargs) -> np.ndarray:
    """Build, discretize and simulate the model for a batch of parameter sets.

    Parameters
    ----------
    params : mapping or array_like, shape (P, n_parameters) or (n_parameters,)
        Driver parameters (see :func:`steer_model.parameters.parameter_names`).
    inputs : array_like, shape (N, m)
        Sampled inputs: for ``structure='ident'`` columns curvature [1/m] and
        lateral error [m]; for ``'closed'`` curvature [1/m], lateral force [N],
        remnant torque [N m], assist torque [N m].
    dt : float
        Sample time [s].
    model : {'full', 'simplified'}
    structure : {'ident', 'closed'}
    vehicle : VehicleParameters, optional
    hold : {'zoh', 'foh'} or sequence
        Input hold(s) of the discretization (see :func:`discretize`).

    Returns
    -------
    ndarray, shape (P, N, p) (or (N, p) for a single set)
        Outputs: ``torque`` [N m], ``wheel_angle`` [rad] (steering-wheel
        angle) and, closed loop, ``lateral_error`` [m].
    """
    system = build_system(params, vehicle, model, structure, validate=validate, **kwargs)
    return lsim(discretize(system, dt, hold), inputs, x0)


class DiscreteStepper:
    """Step one discrete system sample by sample (for a real-time simulator).

    Parameters
    ----------
    system : StateSpace
        A single (unbatched) discrete system.
    x0 : array_like, optional
        Initial state (default zero).
    """

    def __init__(self, system: StateSpace, x0=None):
        if system.dt is None:
            raise ValueError('DiscreteStepper needs a discrete system')
        if system.A.ndim != 2:
            raise ValueError('DiscreteStepper steps a single system, not a batch')
        self.system = system
        n = system.A.shape[0]
        self.x = np.zeros(n) if x0 is None else np.array(x0, dtype=float)

    @property
    def dt(self) -> float:
        """Sample time [s]."""
        return self.system.dt

    def output(self, u) -> np.ndarray:
        """Return the outputs ``C x + D u`` at the current state."""
        return self.system.C @ self.x + self.system.D @ np.asarray(u, float)

    def step(self, u, u_next=None) -> np.ndarray:
        """Return the outputs at the current sample, then advance by one step.

        Parameters
        ----------
        u : array_like, shape (m,)
            Inputs of the current sample.
        u_next : array_like, shape (m,), optional
            Inputs of the next sample, for a system with a first-order hold
            (``system.B_next``); without it the inputs are held (the next
            sample's FOH inputs taken equal to ``u``).
        """
        u = np.asarray(u, dtype=float)
        y = self.output(u)
        x = self.system.A @ self.x + self.system.B @ u
        if self.system.B_next is not None:
            x = x + self.system.B_next @ (u if u_next is None else np.asarray(u_next, float))
        self.x = x
        return y

    def replace_system(self, system: StateSpace) -> None:
        """Switch to another system of the same state dimension (driver change)."""
        if (system.A.shape != self.system.A.shape or system.dt != self.system.dt
                or system.hold != self.system.hold):
            raise ValueError('replacement system must have the same shape, sample time and '
                             'input holds')
        self.system = system
