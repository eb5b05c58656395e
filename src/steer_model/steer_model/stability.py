"""Stability of the human-vehicle model (eigenvalues of the continuous A)."""

from __future__ import annotations

from typing import Optional

import numpy as np

from .parameters import VehicleParameters
from .statespace import CLOSED_INPUTS, CLOSED_STATES, build_system

__all__ = [
    'max_real_eigenvalue',
    'shared_loop_eigenvalues',
    'shared_loop_max_real_eigenvalue',
    'assisted_loop_eigenvalues',
    'damping_ratios',
    'min_damping_ratio',
    'is_stable',
    'require_stable',
    'UnstableModelError',
]


class UnstableModelError(ValueError):
    """A parameter set gives an unstable system where a stable one is required."""


def max_real_eigenvalue(params, vehicle: Optional[VehicleParameters] = None,
                        model: str = 'full', structure: str = 'ident', **kwargs):
    """Largest real part of the eigenvalues of ``A`` [1/s], batched.

    Parameters
    ----------
    params : mapping or array_like, shape (..., n_parameters)
    structure : {'ident', 'closed'}

    Returns
    -------
    float or ndarray, shape (...)
        Negative for an asymptotically stable system.
    """
    system = build_system(params, vehicle, model, structure, **kwargs)
    return np.linalg.eigvals(system.A).real.max(axis=-1)


def shared_loop_eigenvalues(params, vehicle: Optional[VehicleParameters] = None,
                            model: str = 'full', authority=0.0, **kwargs) -> np.ndarray:
    """Eigenvalues of a driver assisted by a copy of itself [1/s], batched.

    Haptic shared control with the driver's own profile: the driver keeps
    steering and the assist adds ``authority`` times the profile's torque, so
    the steering column (Eq. 2-11) feels ``(1 + authority)`` times the
    driver's torque ``T_dr = x_3`` (Eq. A-10).  In the closed-loop structure
    that is the assist input fed back from ``x_3``::

        A_shared = A + authority * B[:, assist_torque] x_3^T

    the same loop as a driver whose ``K_r`` and ``K_t`` are ``1 + authority``
    times larger.  With ``authority = 0`` it is the closed-loop structure's
    ``A``.  The observer of a controller adds only its own (stable) error
    poles when its vehicle model is right (separation).

    Parameters
    ----------
    params : mapping or array_like, shape (..., n_parameters)
    vehicle : VehicleParameters, optional
    model : {'full', 'simplified'}
    authority : float or array_like
        Share of the profile's torque the assist adds [-], broadcast against
        the batch of ``params``.

    Returns
    -------
    ndarray, shape (..., 9), complex
    """
    system = build_system(params, vehicle, model, 'closed', **kwargs)
    gain = np.asarray(authority, dtype=float)
    if not np.all(np.isfinite(gain)):
        raise ValueError('authority must be finite')
    feedback = np.zeros(system.A.shape[-2:])
    feedback[:, CLOSED_STATES.index('x_3')] = 1.0
    assist = system.B[..., :, CLOSED_INPUTS.index('assist_torque')]
    return np.linalg.eigvals(system.A + gain[..., None, None] * (assist[..., :, None] * feedback))


#: Indices in :data:`~steer_model.statespace.CLOSED_STATES` of the driver's
#: own states (lag, delay, torque), the rest being the vehicle's and the column's.
_DRIVER_STATES = tuple(CLOSED_STATES.index(name) for name in ('x_1', 'x_2', 'x_3'))


def assisted_loop_eigenvalues(human, assist, vehicle: Optional[VehicleParameters] = None,
                              human_model: str = 'full', assist_model: str = 'full',
                              authority=0.0, **kwargs) -> np.ndarray:
    """Eigenvalues of a driver assisted by the profile of *another* driver [1/s], batched.

    Haptic shared control when the profile steering the assist is not the
    driver's (the driver changed, or the assist still runs an older
    profile): the human's closed loop (Eq. 2-9 to 2-11, A-1 to A-18) plus a
    second copy of the driver's states (lag, delay, torque; Eq. A-3, A-9,
    A-18) with the assist profile's parameters, fed by the same vehicle and
    column, whose torque ``x_3'`` the column feels ``authority`` times::

        [ A_h                       authority * b_assist e_3^T ]
        [ A_a[driver, vehicle]      A_a[driver, driver]        ]

    With ``assist`` equal to ``human`` the eigenvalues are those of
    :func:`shared_loop_eigenvalues` and the driver-alone poles of the
    difference of the two copies (which nothing excites).  As there, the
    controller's observer only adds its own error poles (separation).

    Parameters
    ----------
    human, assist : mapping or array_like, shape (..., n_parameters)
        Parameters of the driver steering and of the assist's profile
        (broadcast against each other and ``authority``).
    vehicle : VehicleParameters, optional
    human_model, assist_model : {'full', 'simplified'}
    authority : float or array_like
        Share of the assist profile's torque applied [-].

    Returns
    -------
    ndarray, shape (..., 12), complex
        The human loop's 9 states (:data:`~steer_model.statespace.CLOSED_STATES`)
        and the assist's 3 driver states.
    """
    human_system = build_system(human, vehicle, human_model, 'closed', **kwargs)
    assist_system = build_system(assist, vehicle, assist_model, 'closed', **kwargs)
    gain = np.asarray(authority, dtype=float)
    if not np.all(np.isfinite(gain)):
        raise ValueError('authority must be finite')
    A_h, A_a = human_system.A, assist_system.A
    batch = np.broadcast_shapes(A_h.shape[:-2], A_a.shape[:-2], gain.shape)
    n = A_h.shape[-1]
    driver = list(_DRIVER_STATES)
    others = [k for k in range(n) if k not in driver]
    A = np.zeros(batch + (n + 3, n + 3))
    A[..., :n, :n] = A_h
    # the assist's driver states: their own dynamics, and their inputs from the
    # vehicle and the column (the same states as the human's)
    A[..., n:, n:] = A_a[..., driver, :][..., :, driver]
    A[..., n:, others] = A_a[..., driver, :][..., :, others]
    assist_input = human_system.B[..., :, CLOSED_INPUTS.index('assist_torque')]
    A[..., :n, n + 2] = gain[..., None] * assist_input
    return np.linalg.eigvals(A)


def shared_loop_max_real_eigenvalue(params, vehicle: Optional[VehicleParameters] = None,
                                    model: str = 'full', authority=0.0, **kwargs):
    """Largest real part of :func:`shared_loop_eigenvalues` [1/s].

    Returns
    -------
    float or ndarray
        Negative for an asymptotically stable shared loop.
    """
    return shared_loop_eigenvalues(params, vehicle, model, authority, **kwargs).real.max(axis=-1)


def damping_ratios(eigenvalues) -> np.ndarray:
    """Damping ratio ``-Re(lambda) / |lambda|`` of each pole [-].

    Parameters
    ----------
    eigenvalues : array_like, shape (..., n)
        Continuous-time poles [1/s].

    Returns
    -------
    ndarray, shape (..., n)
        1 for a real stable pole, 0 for a pole on the imaginary axis (or at
        0), negative when unstable.  A lightly damped mode (ratio near 0)
        amplifies noise near its frequency by about ``1 / (2 ratio)``.
    """
    poles = np.asarray(eigenvalues)
    magnitude = np.abs(poles)
    return np.where(magnitude > 0, -poles.real / np.where(magnitude > 0, magnitude, 1.0), 0.0)


def min_damping_ratio(eigenvalues) -> np.ndarray:
    """Smallest :func:`damping_ratios` of a set of poles [-], shape ``(...)``."""
    return damping_ratios(eigenvalues).min(axis=-1)


def is_stable(params, vehicle=None, model='full', structure='ident', margin: float = 0.0,
              **kwargs):
    """Return ``True`` where every eigenvalue has real part below ``-margin``."""
    return max_real_eigenvalue(params, vehicle, model, structure, **kwargs) < -margin


def require_stable(params, vehicle=None, model='full', structure='closed', **kwargs) -> None:
    """Raise :class:`UnstableModelError` (a ``ValueError``) with the reason if unstable."""
    worst = float(np.max(max_real_eigenvalue(params, vehicle, model, structure, **kwargs)))
    if worst >= 0.0:
        kind = 'closed-loop lane keeping' if structure == 'closed' else 'identification'
        raise UnstableModelError(
            f'driver parameters give an unstable {kind} system (largest eigenvalue real part '
            f'{worst:+.3f} 1/s); the thesis\'s parameter sets are not closed-loop stable, '
            f'see steer_model.profiles for stable drivers')
