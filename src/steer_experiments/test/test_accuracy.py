"""The Cramer-Rao bound of a drive (steer_experiments.accuracy.cramer_rao_bound)."""

import pytest
from steer_estimator import FitSettings, fit
from steer_model.datasets import remnant_drive
from steer_model.observer import DisturbancePrior
from steer_model.profiles import get_driver

from steer_experiments.accuracy import cramer_rao_bound

#: the drives' wind acts at the centre of gravity: no yaw moment to allow for
CG_WIND = DisturbancePrior(moment_std=0.0)


def test_the_cramer_rao_bound_is_what_the_fits_state_and_shrinks_with_the_window():
    spec = get_driver('stiff')
    long_run, long_truth = remnant_drive(spec, 0.15, 1200.0, duration=120.0, seed=1)
    run, truth = remnant_drive(spec, 0.15, 1200.0, duration=60.0, seed=1)
    bound, longer = cramer_rao_bound(run, truth), cramer_rao_bound(long_run, long_truth)
    gains = ('G*K_p', 'G*K_c', 'K_t')
    for name, joint in bound['joint'].items():
        # knowing the remnant's spectrum can only help (a Schur complement)
        assert bound['noise_known'][name] <= joint * (1 + 1e-9)
        assert 0.6 < longer['joint'][name] / joint < 0.85, name      # about 1/sqrt(2)
    # in closed loop the noise model costs the gains a lot, the time constants little
    assert min(bound['joint'][n] / bound['noise_known'][n] for n in gains) > 1.3
    # the fit's stated standard errors are the bound at its estimate
    result = fit(run, FitSettings(disturbances=CG_WIND, seed=1), truth=spec.values)
    stated = {c['name']: c['std'] / c['value'] for c in result.combinations}
    for name in gains:
        assert 0.7 < stated[name] / bound['joint'][name] < 1.5, (name, stated, bound)
    quiet, quiet_truth = remnant_drive(spec, 0.0, 0.0, duration=20.0, seed=1)
    with pytest.raises(ValueError, match='no remnant'):
        cramer_rao_bound(quiet, quiet_truth)
