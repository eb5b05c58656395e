"""A change test without a fit of the new data: the newest window's score at the pooled profile.

Issue 19: the committed change test (:mod:`steer_estimator.accumulate`) compares each
new 30 s window's *fit* with the pool; the fits' estimates have heavy tails, which is
why one exceedance is not enough.  This script measures a test that fits nothing: the
closed-loop method's whitened residual of the newest window evaluated *at the pooled
profile's parameters* (the AR noise model and the nuisance re-solved on that residual),
and

* the score ``g = J' e / s^2`` with its information ``I = J' J / s^2`` (``J`` the
  Jacobian of the innovations in the log-quantities, the AR columns projected out), as
  the one-step estimate ``delta = I^-1 g`` against ``I^-1 + C_pool`` over the
  quantities the window's information determines (:func:`steer_estimator.score`);
* the innovations' variance at the pool against the window's own fit's (a likelihood
  ratio ``M log(s_pool^2 / s_fit^2)``, the fit being the one the online core made anyway).

Two steps:

``record``  runs ``bench/accumulate_mc.py``'s Monte Carlo (the same drives, seeds and
            online core) and records, besides every window the accumulator is given
            (``--windows``), the pool before each window (the profile and the windows'
            pool), the block fits, each window fit's innovation variance, and every drive's
            samples (``--tables DIR``, one ``.npz`` per drive).
``replay``  evaluates the statistics on the recorded drives (no fits: an observer and
            one Jacobian per window) and prints the detections, false changes and the
            null distribution beside the committed rule's.

    .venv/bin/python bench/score_test.py record --seed 19 --out /tmp/s19.jsonl --tables /tmp/s19
    .venv/bin/python bench/score_test.py replay /tmp/s19.jsonl /tmp/s29.jsonl
"""

import argparse
import json
import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import accumulate_mc  # noqa: E402

_BASE = accumulate_mc.WindowRecorder


def _profile_json(profile):
    if profile is None:
        return None
    return {'values': [profile.values[n] for n in profile.names],
            'cov': np.nan_to_num(profile.log_covariance, nan=0.0).tolist(),
            'determined': [bool(profile.determined.get(n, False)) for n in profile.names],
            'windows': int(profile.windows), 'data_s': float(profile.data_s),
            'block_fits': int(profile.block_fits)}


class ScoreRecorder(_BASE):
    """:class:`accumulate_mc.WindowRecorder` plus the pool before each window and block fits."""

    def __init__(self):
        super().__init__()
        from steer_estimator import accumulate
        original = accumulate.Accumulator.add_block
        recorder = self

        def add_block(accumulator, result, start_s, end_s, reason=None):
            used = original(accumulator, result, start_s, end_s, reason)
            recorder.blocks.append({'start': float(start_s), 'end': float(end_s),
                                    'used': bool(used), 'after': len(recorder.log) - 1})
            return used

        self.blocks = []
        accumulate.Accumulator.add_block = add_block
        restore = self._restore

        def _restore():
            restore()
            accumulate.Accumulator.add_block = original
        self._restore = _restore

    @staticmethod
    def entry(accumulator, result, start_s, end_s):
        entry = _BASE.entry(accumulator, result, start_s, end_s)
        entry['profile'] = _profile_json(accumulator.profile)
        entry['wpool'] = None
        if accumulator._names is not None and accumulator._windows:
            estimate, covariance, informed = accumulator._pooled(accumulator._windows_sums)
            _, scale = accumulator._scatter(estimate, informed, accumulator._windows_sums)
            entry['wpool'] = {'x': np.nan_to_num(estimate).tolist(),
                              'C': np.nan_to_num(covariance * scale).tolist(),
                              'informed': informed.tolist(),
                              'windows': int(accumulator._windows)}
        if result is not None and getattr(result, 'noise_model', None):
            entry['fit'] = {'innovation_variance': result.noise_model['innovation_variance'],
                            'order': len(result.noise_model['coefficients']),
                            'n': int(result.n_samples),
                            'parameters': dict(result.parameters)}
        return entry

    def take(self):
        log = super().take()
        blocks, self.blocks = self.blocks, []
        if log:
            log[0]['blocks'] = blocks
        return log


def record(args):
    """Run accumulate_mc's Monte Carlo with :class:`ScoreRecorder` and the drives' tables."""
    from steer_estimator import track as track_module
    os.makedirs(args.tables, exist_ok=True)
    original = track_module.track
    counter = {'k': 0}

    def track(drive, config):
        path = os.path.join(args.tables, f'drive{counter["k"]:03d}.npz')
        counter['k'] += 1
        np.savez_compressed(path, **{n: getattr(drive, n) for n in (
            't', 'curvature', 'lateral_error', 'torque', 'wheel_angle', 'speed', 'yaw_rate',
            'heading_error', 'lateral_acceleration')})
        return original(drive, config)

    track_module.track = track
    accumulate_mc.WindowRecorder = ScoreRecorder
    mc_args = argparse.Namespace(drives=args.drives, switch_drives=args.switch_drives,
                                 duration=args.duration, window_s=30.0, hop_s=5.0,
                                 seed=args.seed, block_s=240.0, only='', windows=True,
                                 out=args.out)
    try:
        accumulate_mc.run(mc_args)
    finally:
        track_module.track = original


def main():
    """Record or replay (module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    sub = parser.add_subparsers(dest='command', required=True)
    rec = sub.add_parser('record')
    rec.add_argument('--seed', type=int, default=19)
    rec.add_argument('--drives', type=int, default=8)
    rec.add_argument('--switch-drives', type=int, default=6)
    rec.add_argument('--duration', type=float, default=300.0)
    rec.add_argument('--out', required=True)
    rec.add_argument('--tables', required=True)
    rep = sub.add_parser('replay')
    rep.add_argument('files', nargs='+')
    args = parser.parse_args()
    if args.command == 'record':
        record(args)
    else:
        replay_main(args)


def replay_main(args):
    raise SystemExit('replay: not yet')


if __name__ == '__main__':
    main()
