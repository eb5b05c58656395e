"""Measurement noise on the driver's inputs: measured from the data, smoothed away.

The closed-loop method regresses the driver's torque on signals that are
*measured*: the road curvature (the far-point angle), the wheel angle (the
neuromuscular reflex) and the speed (the model's matrices).  White sensor
noise on a regressor biases a regression towards zero (errors in
variables), and the prediction-error fit makes it worse: its noise model
whitens the innovations, which weights the high frequencies where the
remnant is weak -- exactly where a white sensor noise dominates the signal.
Measured on the ``smooth`` driver (60 s, remnant 0.2 N m): 1 mrad of wheel
angle noise moved G*K_p, G*K_c, K_t by -37 to -47 % (10 sigma), 1e-5 1/m of
curvature noise by -22 to -27 %.

The remedy here is regression calibration: each input is replaced by its
minimum-mean-square-error estimate given the measurement, whose error is
uncorrelated with the estimate, so that the regression on it is not
attenuated (the error joins the innovations).  The noise level is read off
the data: a steering angle, a road curvature or a speed has no power left
near the Nyquist frequency of a 100 Hz log, so a *flat* top of the spectrum
is the sensor's white noise, and a falling one means no measurable noise
(a noise-free simulation is left exactly as it is).  The estimate is the
non-causal Wiener smoother ``H = S_x / (S_x + S_n)`` with ``S_x`` the
measured spectrum minus the floor.

Hand-written: scipy has Welch's spectrum (used) but no Wiener smoother with
a measured signal spectrum (``scipy.signal.wiener`` is a local-variance
image filter).

Measured with it (same drive): wheel-angle noise -8 to -11 % (noise-free:
-2 to -5 %, within one sigma), curvature noise -3 to -6 %.
"""

from __future__ import annotations

import dataclasses
from typing import Dict, Optional, Tuple

import numpy as np
import scipy.fft
import scipy.signal

__all__ = ['welch_density', 'white_floor', 'wiener_smooth', 'InputNoise', 'smooth_inputs',
           'SMOOTHED_INPUTS']

#: Signals of a window that are smoothed when their spectrum has a white floor.
SMOOTHED_INPUTS = ('curvature', 'wheel_angle', 'speed')

#: Segment length of the Welch spectrum [samples].
_SEGMENT = 256
#: Ratio of the spectrum in 50-70 % of Nyquist to that in 80-100 % below which the
#: top of the spectrum counts as flat (white noise: 1; a signal falls much faster).
_FLATNESS = 1.5


def welch_density(signal, dt: float, segment: int = _SEGMENT):
    """Welch's one-sided power spectral density, all segments in one FFT call.

    What ``scipy.signal.welch(signal, fs=1 / dt, nperseg=segment)`` returns
    (Hann window, half-overlapping segments, each segment's mean removed,
    density scaling, the mean over the segments), to rounding.  Why
    hand-written: scipy's ``welch`` (through ``ShortTimeFFT``) transforms the
    segments one at a time; a fit smooths three inputs and measures their
    floors, six spectra per window (measured: a third of a warm refit).

    Parameters
    ----------
    signal : array_like, shape (N,)
        Uniformly sampled signal, ``N >= segment`` (any unit).
    dt : float
        Sample time [s].
    segment : int
        Segment length [samples] (even).

    Returns
    -------
    frequency : ndarray, shape (segment // 2 + 1,)
        [Hz].
    power : ndarray, shape (segment // 2 + 1,)
        [the signal's unit squared per Hz].
    """
    x = np.asarray(signal, dtype=float)
    window = scipy.signal.get_window('hann', segment)
    step = segment - segment // 2
    segments = np.lib.stride_tricks.sliding_window_view(x, segment)[::step]
    segments = segments - segments.mean(axis=1, keepdims=True)
    spectra = scipy.fft.rfft(segments * window, axis=1)
    power = (spectra.real ** 2 + spectra.imag ** 2) * (dt / float(window @ window))
    power[:, 1:-1 if segment % 2 == 0 else None] *= 2.0
    return scipy.fft.rfftfreq(segment, dt), power.mean(axis=0)


def white_floor(signal, dt: float) -> float:
    """Measure the standard deviation of a white noise on ``signal`` (0 if none).

    Parameters
    ----------
    signal : array_like, shape (N,)
        Uniformly sampled signal (any unit).
    dt : float
        Sample time [s].

    Returns
    -------
    float
        The noise's standard deviation [the signal's unit]: the median of the
        Welch spectrum in the top fifth of the band, when the top of the
        spectrum is flat (see the module docstring); 0 when it falls (no
        white noise is measurable) or the window is too short.
    """
    x = np.asarray(signal, dtype=float)
    if x.size < 2 * _SEGMENT or not np.all(np.isfinite(x)):
        return 0.0
    frequency, power = welch_density(x - np.mean(x), dt)
    nyquist = 0.5 / dt
    middle = np.median(power[(frequency > 0.5 * nyquist) & (frequency <= 0.7 * nyquist)])
    top = np.median(power[frequency > 0.8 * nyquist])
    if not (top > 0.0) or middle / top >= _FLATNESS:
        return 0.0
    # one-sided density of white noise of variance s^2: 2 s^2 dt
    return float(np.sqrt(top / (2.0 * dt)))


def wiener_smooth(signal, dt: float, noise_std: float) -> np.ndarray:
    """Non-causal Wiener smoother of ``signal`` with white noise of ``noise_std``.

    Parameters
    ----------
    signal : array_like, shape (N,)
        Uniformly sampled measurement.
    dt : float
        Sample time [s].
    noise_std : float
        Standard deviation of its white noise [the signal's unit]; 0 returns
        the signal unchanged (a copy).

    Returns
    -------
    ndarray, shape (N,)
        ``H * signal`` with the zero-phase gain ``H = max(0, 1 - S_n / S_y)``
        (``S_y`` the measurement's Welch spectrum, ``S_n`` the noise's), the
        ends extended by reflection so that they are not pulled to zero.
    """
    x = np.asarray(signal, dtype=float)
    if not noise_std > 0.0:
        return x.copy()
    return _wiener_apply([_wiener_plan(x, dt, noise_std)])[0]


def _wiener_plan(x: np.ndarray, dt: float, noise_std: float):
    """Return what :func:`wiener_smooth` transforms: the extended signal, its gain, the trend."""
    n = x.size
    trend = np.polyval(np.polyfit(np.arange(n), x, 1), np.arange(n))
    rest = x - trend
    frequency, power = welch_density(rest, dt, min(_SEGMENT, n))
    floor = 2.0 * noise_std ** 2 * dt
    # Point-symmetric extension at both ends (as scipy's filtfilt): the value and the
    # slope continue, so that the smoother does not round a kink at the window's ends.
    # The centre of symmetry is a parabola fitted to the first (last) samples, not the
    # end sample: that is as noisy as any, and a noisy centre shifts the whole
    # extension. The fit spans about one period of the smoother's cut-off (where its
    # gain falls to 1/2): as long as the noise allows, as short as the signal needs.
    passing = power[1:] > 2.0 * floor                 # (bin 0: the mean, detrended)
    cutoff = frequency[1:][np.argmin(passing)] if not np.all(passing) else frequency[-1]
    m = int(np.clip(round(1.0 / (cutoff * dt)), 10, max(10, n // 4)))
    m = min(m, n)
    ends = np.arange(m)
    left = np.polyval(np.polyfit(ends, rest[:m], 2), 0.0)
    right = np.polyval(np.polyfit(ends, rest[-m:], 2), m - 1.0)
    extended = np.concatenate([2.0 * left - rest[n - 1:0:-1], rest,
                               2.0 * right - rest[-2::-1]])
    grid = scipy.fft.rfftfreq(extended.size, dt)
    gain = np.clip(1.0 - floor / np.maximum(np.interp(grid, frequency, power), 1e-300), 0.0, 1.0)
    gain[0] = 1.0
    return extended, gain, trend


def _wiener_apply(plans) -> list:
    """Apply :func:`_wiener_plan`'s gains, the plans of one length in one transform each way.

    The extended signal (``3 N - 2`` samples) is transformed at its own
    length -- a faster length would change the smoother, whose gain is
    defined on that length's frequency grid.  Such a length can have a large
    prime factor (``N = 6000``: 17,998 = 2 x 8,999), which pocketfft does by
    Bluestein's algorithm: ``scipy.fft`` on the inputs of a window together
    (one set-up of the chirp for all) takes less than half the time of
    ``numpy.fft`` one at a time (measured, three inputs of 6,000 samples:
    5.9 against 9.9 ms for the transforms), and gives the same numbers to
    rounding (``test_fast_paths.py``).
    """
    out = [None] * len(plans)
    by_length = {}
    for i, (extended, _, _) in enumerate(plans):
        by_length.setdefault(extended.size, []).append(i)
    for size, members in by_length.items():
        stack = np.stack([plans[i][0] for i in members])
        gains = np.stack([plans[i][1] for i in members])
        smoothed = scipy.fft.irfft(scipy.fft.rfft(stack, axis=1) * gains, size, axis=1)
        n = (size + 2) // 3
        for row, i in enumerate(members):
            out[i] = smoothed[row, n - 1:2 * n - 1] + plans[i][2]
    return out


@dataclasses.dataclass(frozen=True)
class InputNoise:
    """The white noise measured on a window's inputs, and what was done with it.

    Attributes
    ----------
    std : dict
        Per smoothed input (:data:`SMOOTHED_INPUTS` present in the window),
        the measured noise standard deviation [1/m, rad, m/s]; 0 means none
        was measurable (the input was used as measured).
    """

    std: Dict[str, float]

    def smoothed(self) -> Tuple[str, ...]:
        """Return the names of the inputs that were smoothed."""
        return tuple(n for n, s in self.std.items() if s > 0.0)

    def to_json_dict(self) -> Dict[str, float]:
        """Return the floors by input name (JSON-ready)."""
        return dict(self.std)


def smooth_inputs(data, dt: Optional[float] = None):
    """Replace a window's noisy inputs by their Wiener estimates.

    Parameters
    ----------
    data : steer_model.io.SignalTable
        Uniformly sampled window.
    dt : float, optional
        Its sample time [s] (default: from ``data.t``).

    Returns
    -------
    (SignalTable, InputNoise)
        The window with ``curvature``, ``wheel_angle`` and ``speed`` (when
        present) smoothed where a white floor was measured, and the floors.
    """
    dt = float(np.median(np.diff(data.t))) if dt is None else float(dt)
    plans, std = {}, {}
    for name in SMOOTHED_INPUTS:
        values = getattr(data, name, None)
        if values is None:
            continue
        noise = white_floor(values, dt)
        std[name] = noise
        if noise > 0.0:
            plans[name] = _wiener_plan(np.asarray(values, dtype=float), dt, noise)
    # wiener_smooth of each, the transforms of all together (_wiener_apply)
    changes = dict(zip(plans, _wiener_apply(list(plans.values()))))
    return (data.replace(**changes) if changes else data), InputNoise(std)
