"""Stability of the human-vehicle model (eigenvalues of the continuous A)."""

from __future__ import annotations

from typing import Optional

import numpy as np

from .parameters import VehicleParameters
from .statespace import build_system

__all__ = [
    'max_real_eigenvalue',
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
