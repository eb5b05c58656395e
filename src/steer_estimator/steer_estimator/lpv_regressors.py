"""The closed-loop method's regressor filters at a speed that changes (frozen-speed LPV).

At a constant speed the driver's torque is linear in four coefficients with
time-invariant filters (:mod:`steer_estimator.closed_loop`).  When the speed
``V(t)`` changes, the driver's gains change with it (Eq. A-4, A-10, the
matrices of ``docs/model.md`` at each sample interval's speed ``V_k``)::

    x_2 = Lag_tau[ K_p theta_far - (K_c / V_k) (T_L/T_I theta_near + (1 - T_L/T_I) x_1) ]
    T   = NMS[ G_k (2 x_2 - w) ] - K_t NMS[theta_wheel],    G_k = K_r V_k + K_t

(``w`` the bracket inside ``Lag_tau``, ``NMS = 1 / (T_N s + 1)``).  With a
reference speed ``V_ref`` (the window's mean), ``G_ref = K_r V_ref + K_t``,
``lambda = K_r V_ref / G_ref`` and ``nu_k = V_k / V_ref - 1``, ``G_k = G_ref
(1 + lambda nu_k)`` and the torque is *exactly* linear in seven coefficients::

    T = G_ref K_p (far + lambda far_v)
        - G_ref K_c [T_L/T_I (near + lambda near_v) + (1 - T_L/T_I) (lag + lambda lag_v)]
        - K_t wheel

with the regressors (:data:`LPV_REGRESSOR_NAMES`)

* ``far = P[D_far rho]``, ``near = P[theta_near / V]``, ``lag = P[x_1 / V]``,
  ``wheel = NMS[theta_wheel]``, with ``P[u] = NMS[2 Lag_tau[u] - u]`` and the
  gain ``1 / V_k`` applied over each interval *inside* the filters (between
  ``Lag_T_I`` and ``Lag_tau`` for ``lag``);
* ``far_v``, ``near_v``, ``lag_v``: the same with ``nu_k`` applied at the
  neuromuscular stage's input.

At a constant speed ``V``, ``near`` and ``lag`` are the constant-speed
regressors over ``V`` and the ``_v`` regressors vanish: ``K_r`` drops out,
which is the model's non-identifiability at constant speed.

Exact discretization.  Over interval ``k`` the speed is ``V_k``, so the gains
are constants there and each stage's response over the interval is the
time-invariant one times the gain: the kernel below steps the *same* exact
first-order-hold discretization as the constant-speed regressors
(:func:`steer_estimator.closed_loop.regressor_system`), multiplying the
terms that pass through a gain by it.  A ``_v`` regressor's neuromuscular
state gets ``nu_k`` times the increment of its plain twin over the interval
(their inputs differ by that factor only).  Why hand-written: a
time-varying recursion is a loop over samples; numba compiles it, with the
sparsity of the filters (45 products per sample and member) written out.
"""

from __future__ import annotations

import numba
import numpy as np
from steer_model.simulate import SERIAL_BATCH

__all__ = ['LPV_REGRESSOR_NAMES', 'lpv_regressors']

#: Outputs of :func:`lpv_regressors`, in order.
LPV_REGRESSOR_NAMES = ('far', 'near', 'near_lag', 'wheel', 'far_v', 'near_v', 'near_lag_v')


def _kernel_source(Ad, Bd, Bn, u, gain, nu, y):  # pragma: no cover - compiled
    # Ad (P, 8, 8), Bd, Bn (P, 8, 3): the first-order-hold discretization of the
    # constant-speed regressor filters (states q_far, b_far, q_near, b_near, x_1,
    # q_lag, b_lag, b_wheel; inputs curvature, near-point angle, wheel angle).
    # u (N, 3); gain, nu (N - 1,) per interval; y (P, N, 7).
    n_batch = Ad.shape[0]
    n_steps = u.shape[0]
    for b in numba.prange(n_batch):
        a00 = Ad[b, 0, 0]
        a10 = Ad[b, 1, 0]
        a11 = Ad[b, 1, 1]
        bf0 = Bd[b, 0, 0]
        bf1 = Bd[b, 1, 0]
        nf0 = Bn[b, 0, 0]
        nf1 = Bn[b, 1, 0]
        a22 = Ad[b, 2, 2]
        a32 = Ad[b, 3, 2]
        a33 = Ad[b, 3, 3]
        bn2 = Bd[b, 2, 1]
        bn3 = Bd[b, 3, 1]
        nn2 = Bn[b, 2, 1]
        nn3 = Bn[b, 3, 1]
        a44 = Ad[b, 4, 4]
        b4 = Bd[b, 4, 1]
        n4 = Bn[b, 4, 1]
        a54 = Ad[b, 5, 4]
        a55 = Ad[b, 5, 5]
        a64 = Ad[b, 6, 4]
        a65 = Ad[b, 6, 5]
        a66 = Ad[b, 6, 6]
        b5 = Bd[b, 5, 1]
        b6 = Bd[b, 6, 1]
        n5 = Bn[b, 5, 1]
        n6 = Bn[b, 6, 1]
        a77 = Ad[b, 7, 7]
        b7 = Bd[b, 7, 2]
        n7 = Bn[b, 7, 2]
        qf = 0.0
        bf = 0.0
        bfv = 0.0
        qn = 0.0
        bn = 0.0
        bnv = 0.0
        x1 = 0.0
        ql = 0.0
        bl = 0.0
        blv = 0.0
        bw = 0.0
        for k in range(n_steps):
            y[b, k, 0] = bf
            y[b, k, 1] = bn
            y[b, k, 2] = bl
            y[b, k, 3] = bw
            y[b, k, 4] = bfv
            y[b, k, 5] = bnv
            y[b, k, 6] = blv
            if k + 1 < n_steps:
                g = gain[k]
                v = nu[k]
                r0 = u[k, 0]
                r1 = u[k + 1, 0]
                t0 = u[k, 1]
                t1 = u[k + 1, 1]
                d0 = u[k, 2]
                d1 = u[k + 1, 2]
                qf_next = a00 * qf + bf0 * r0 + nf0 * r1
                bf_next = a10 * qf + a11 * bf + bf1 * r0 + nf1 * r1
                bfv = a11 * bfv + v * (bf_next - a11 * bf)
                qn_next = a22 * qn + g * (bn2 * t0 + nn2 * t1)
                bn_next = a32 * qn + a33 * bn + g * (bn3 * t0 + nn3 * t1)
                bnv = a33 * bnv + v * (bn_next - a33 * bn)
                x1_next = a44 * x1 + b4 * t0 + n4 * t1
                ql_next = a55 * ql + g * (a54 * x1 + b5 * t0 + n5 * t1)
                bl_next = a65 * ql + a66 * bl + g * (a64 * x1 + b6 * t0 + n6 * t1)
                blv = a66 * blv + v * (bl_next - a66 * bl)
                bw = a77 * bw + b7 * d0 + n7 * d1
                qf = qf_next
                bf = bf_next
                qn = qn_next
                bn = bn_next
                x1 = x1_next
                ql = ql_next
                bl = bl_next


#: The kernel with the members in numba's threads, and in the calling thread for
#: batches smaller than :data:`steer_model.simulate.SERIAL_BATCH` (a
#: Levenberg-Marquardt evaluation: waking the threads costs more than a member).
_KERNEL = numba.njit(parallel=True, cache=True)(_kernel_source)
_KERNEL_SERIAL = numba.njit(cache=True)(_kernel_source)


def lpv_regressors(discrete, inputs: np.ndarray, gain: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """Return the seven regressors of a batch of (T_I, tau_p) at a changing speed.

    Parameters
    ----------
    discrete : StateSpace
        The first-order-hold discretization of
        :func:`steer_estimator.closed_loop.regressor_system` (batch ``P``).
    inputs : ndarray, shape (N, 3)
        Curvature [1/m], near-point angle [rad], wheel angle [rad].
    gain : ndarray, shape (N - 1,)
        ``1 / V_k`` of each sample interval [s/m].
    nu : ndarray, shape (N - 1,)
        ``V_k / V_ref - 1`` of each interval.

    Returns
    -------
    ndarray, shape (P, N, 7)
        :data:`LPV_REGRESSOR_NAMES`, from a zero state at the first sample.
    """
    Ad = np.ascontiguousarray(discrete.A, dtype=float)
    Bd = np.ascontiguousarray(discrete.B, dtype=float)
    Bn = np.ascontiguousarray(discrete.B_next, dtype=float)
    u = np.ascontiguousarray(inputs, dtype=float)
    n = u.shape[0]
    gain = np.ascontiguousarray(gain, dtype=float)
    nu = np.ascontiguousarray(nu, dtype=float)
    if gain.shape != (max(n - 1, 0),) or nu.shape != gain.shape:
        raise ValueError(f'gain and nu need one value per sample interval ({n - 1}), got '
                         f'{gain.shape} and {nu.shape}')
    y = np.empty((Ad.shape[0], n, 7))
    kernel = _KERNEL_SERIAL if Ad.shape[0] < SERIAL_BATCH else _KERNEL
    with np.errstate(all='ignore'):
        kernel(Ad, Bd, Bn, u, gain, nu, y)
    return y
