"""Tests of the accumulation of one driver's windows and of the change test (accumulate.py)."""

import math
import types

import numpy as np
import pytest
import scipy.stats
from steer_estimator.accumulate import (Accumulator, AccumulatorConfig, NOT_DETERMINED_PREFIX,
                                        quantity_names, window_information)
from steer_estimator.estimation import FitSettings, fit
from steer_model.datasets import remnant_drive
from steer_model.parameters import SIMPLIFIED_PARAMETER_NAMES

TRUTH = {'K_p': 2.0, 'K_c': 15.0, 'T_I': 0.6, 'T_L': 2.2, 'tau_p': 0.07}
#: relative one-sigma errors of one window and their correlation (a T_I/T_L pair, a gain pair)
RELATIVE = np.array([0.12, 0.15, 0.08, 0.09, 0.25])
CORRELATION = np.array([[1.0, 0.6, 0.0, 0.0, 0.0],
                        [0.6, 1.0, 0.2, 0.0, 0.0],
                        [0.0, 0.2, 1.0, 0.7, 0.3],
                        [0.0, 0.0, 0.7, 1.0, 0.2],
                        [0.0, 0.0, 0.3, 0.2, 1.0]])
LOG_COV = CORRELATION * np.outer(RELATIVE, RELATIVE)


def plain_config(**changes):
    """Return the pool's settings in logs, without the systematic floor (exact algebra)."""
    return AccumulatorConfig(**dict(dict(linear=(), systematic=0.0), **changes))


def fake_fit(truth=TRUTH, rng=None, refusal=None, stable=True, scale=1.0, log_cov=LOG_COV):
    """Make a FitResult-like simplified-model fit drawn around ``truth`` in log space."""
    names = SIMPLIFIED_PARAMETER_NAMES
    cov = log_cov * scale ** 2
    centre = np.log([truth[n] for n in names])
    logs = centre if rng is None else rng.multivariate_normal(centre, cov)
    values = dict(zip(names, np.exp(logs).tolist()))
    std = {n: values[n] * math.sqrt(cov[i, i]) for i, n in enumerate(names)}
    return types.SimpleNamespace(
        model='simplified', parameter_names=names, parameters=values, std=std,
        combinations=[], uncertainty=types.SimpleNamespace(log_covariance=cov.copy()),
        reference_speed=25.0, refusal=refusal, stable=stable)


def feed(accumulator, fits, window_s=30.0, hop_s=30.0, t0=0.0, dt=0.01):
    """Add fits as windows ending every ``hop_s``; return the updates."""
    updates = []
    for k, result in enumerate(fits):
        end = t0 + window_s - dt + k * hop_s
        updates.append(accumulator.add(result, end - window_s + dt, end))
    return updates


def test_quantity_names():
    assert quantity_names('full') == ('G*K_p', 'G*K_c', 'K_t', 'T_I', 'T_L', 'tau_p')
    assert quantity_names('simplified') == SIMPLIFIED_PARAMETER_NAMES
    with pytest.raises(ValueError):
        quantity_names('other')


def test_config_is_validated():
    for bad in ({'alpha': 0.0}, {'alpha': 1.0}, {'consecutive': 0}, {'forgetting_s': -1.0},
                {'forgetting_s': math.nan}, {'max_relative_std': 0.0}, {'systematic': -0.1}):
        with pytest.raises(ValueError):
            AccumulatorConfig(**bad)
    assert not AccumulatorConfig().forgetting
    assert AccumulatorConfig(forgetting_s=60.0).forgetting


def test_pooled_estimate_is_the_information_weighted_mean_with_its_covariance():
    rng = np.random.default_rng(1)
    fits = [fake_fit(rng=rng, scale=s) for s in (1.0, 2.0, 0.7)]
    accumulator = Accumulator(plain_config(scale_by_scatter=False))
    profile = feed(accumulator, fits)[-1].profile
    infos = [np.linalg.inv(LOG_COV * s ** 2) for s in (1.0, 2.0, 0.7)]
    logs = [np.log([f.parameters[n] for n in SIMPLIFIED_PARAMETER_NAMES]) for f in fits]
    total = sum(infos)
    expected = np.linalg.solve(total, sum(i @ x for i, x in zip(infos, logs)))
    got = np.log([profile.values[n] for n in SIMPLIFIED_PARAMETER_NAMES])
    np.testing.assert_allclose(got, expected, rtol=1e-10)
    np.testing.assert_allclose(profile.log_covariance, np.linalg.inv(total), rtol=1e-8,
                               atol=1e-15)
    assert profile.windows == 3 and profile.data_s == pytest.approx(3 * 29.99)
    assert profile.stint_start_s == pytest.approx(0.0)


def _coverage(scale_by_scatter, runs=1000, windows=8, seed=2):
    rng = np.random.default_rng(seed)
    names = SIMPLIFIED_PARAMETER_NAMES
    inside = np.zeros(len(names))
    errors, stated = [], []
    for _ in range(runs):
        accumulator = Accumulator(AccumulatorConfig(linear=(), systematic=0.0,
                                                    scale_by_scatter=scale_by_scatter))
        profile = feed(accumulator, [fake_fit(rng=rng) for _ in range(windows)])[-1].profile
        z = np.array([(profile.values[n] - TRUTH[n]) / profile.std[n] for n in names])
        inside += np.abs(z) <= 2.0
        errors.append([math.log(profile.values[n] / TRUTH[n]) for n in names])
        stated.append([profile.std[n] / profile.values[n] for n in names])
    return inside / runs, np.array(errors), np.array(stated)


def test_pooled_sigma_is_honest_by_monte_carlo():
    """1000 drivers x 8 independent windows: the truth inside 2 sigma ~95 % of the time."""
    coverage, errors, stated = _coverage(False)
    assert np.all(coverage > 0.93) and np.all(coverage < 0.97), coverage   # 3 binomial sd
    # the error shrinks as the information says: 1/sqrt(8) of one window's
    rms = np.sqrt(np.mean(errors ** 2, axis=0))
    np.testing.assert_allclose(rms, RELATIVE / math.sqrt(8), rtol=0.08)
    np.testing.assert_allclose(np.median(stated, axis=0), RELATIVE / math.sqrt(8), rtol=0.05)
    # the scatter scaling only widens (never below the information's)
    widened, _, stated_scaled = _coverage(True)
    assert np.all(widened >= coverage) and np.mean(widened) > np.mean(coverage)
    assert np.all(stated_scaled >= stated - 1e-15)


def test_scatter_scaling_catches_optimistic_windows():
    """Windows that scatter twice what they state: the pool's sigma follows the scatter."""
    rng = np.random.default_rng(3)
    names = SIMPLIFIED_PARAMETER_NAMES
    inside_plain = inside_scaled = 0
    for _ in range(200):
        fits = []
        for _ in range(10):
            f = fake_fit(rng=rng, scale=2.0)      # drawn with 2x the error...
            f.uncertainty.log_covariance = LOG_COV.copy()     # ...stating 1x
            f.std = {n: f.parameters[n] * RELATIVE[i] for i, n in enumerate(names)}
            fits.append(f)
        # (a tiny alpha: the change test would see these windows' scatter too)
        plain = feed(Accumulator(plain_config(scale_by_scatter=False, alpha=1e-12)),
                     fits)[-1].profile
        scaled = feed(Accumulator(plain_config(alpha=1e-12)), fits)[-1].profile
        inside_plain += abs(math.log(plain.values['T_I'] / TRUTH['T_I'])) <= \
            2 * plain.std['T_I'] / plain.values['T_I']
        inside_scaled += abs(math.log(scaled.values['T_I'] / TRUTH['T_I'])) <= \
            2 * scaled.std['T_I'] / scaled.values['T_I']
        assert scaled.scatter_ratio > 1.5
    assert inside_plain / 200 < 0.8
    assert inside_scaled / 200 > 0.88


def test_overlapping_windows_are_not_pooled_twice():
    rng = np.random.default_rng(4)
    accumulator = Accumulator(plain_config())
    updates = feed(accumulator, [fake_fit(rng=rng) for _ in range(25)], window_s=30.0, hop_s=5.0)
    pooled = [k for k, u in enumerate(updates) if u.pooled]
    assert pooled == [0, 6, 12, 18, 24]           # every sixth: the windows tile the drive
    assert all('overlaps' in u.note for k, u in enumerate(updates) if k not in pooled
               and not u.exceeded)
    profile = updates[-1].profile
    assert profile.windows == 5 and profile.data_s == pytest.approx(5 * 29.99)
    # the windows in between are still tested against the pool
    assert all(u.tested for u in updates[1:])


def test_refused_windows():
    rng = np.random.default_rng(5)
    accumulator = Accumulator(plain_config(count_unexplained=False))
    feed(accumulator, [fake_fit(rng=rng)])
    undetermined = fake_fit(rng=rng, refusal=f'{NOT_DETERMINED_PREFIX}: T_I is known only to 40 %')
    update = accumulator.add(undetermined, 30.0, 59.99, reason=undetermined.refusal)
    assert update.pooled and update.profile.windows == 2
    low_vaf = fake_fit(rng=rng)
    update = accumulator.add(low_vaf, 60.0, 89.99, reason='VAF 42.00 % below min_vaf 50 %')
    assert not update.pooled and update.tested and not update.exceeded and 'VAF' in update.note
    unstable = fake_fit(rng=rng, refusal='the fitted driver does not keep the lane stably',
                        stable=False)
    update = accumulator.add(unstable, 90.0, 119.99, reason=unstable.refusal)
    assert not update.pooled and not update.tested
    assert accumulator.add(None, 120.0, 149.99, reason='fit failed').profile.windows == 2
    no_refused = Accumulator(plain_config(pool_refused=False))
    feed(no_refused, [fake_fit(rng=rng)])
    assert not no_refused.add(undetermined, 30.0, 59.99, reason=undetermined.refusal).pooled


def test_windows_the_pooled_driver_does_not_explain_count_as_exceedances():
    """Two VAF refusals in a row after a consistent pool: a change, dated after the pool."""
    rng = np.random.default_rng(10)
    accumulator = Accumulator()
    feed(accumulator, [fake_fit(rng=rng) for _ in range(4)])          # 0 .. 119.99 s
    first = accumulator.add(fake_fit(rng=rng), 120.0, 149.99, reason='VAF 3.00 % below 50 %')
    assert first.exceeded and not first.change and not first.pooled
    assert 'not explained' in first.note
    undetermined = fake_fit(rng=rng, refusal=f'{NOT_DETERMINED_PREFIX}: T_L 35 %')
    second = accumulator.add(undetermined, 150.0, 179.99, reason=undetermined.refusal)
    assert not second.exceeded            # tested by its chi-square only: consistent
    third = accumulator.add(fake_fit(rng=rng), 180.0, 209.99, reason='VAF 3.00 % below 50 %')
    fourth = accumulator.add(fake_fit(rng=rng, stable=False), 210.0, 239.99,
                             reason='the fitted driver does not keep the lane stably')
    assert third.exceeded and fourth.change and fourth.profile is None
    # the new stint begins after the last window that passed (ending 179.99 s)
    new = accumulator.add(fake_fit(rng=rng), 240.0, 269.99)
    assert new.pooled and new.profile.stint_start_s == pytest.approx(179.99)


def test_false_alarm_rate_of_one_test_is_alpha():
    """Independent windows of one driver, one exceedance announces: the rate is alpha."""
    rng = np.random.default_rng(6)
    alpha, exceeded, tested = 0.05, 0, 0
    for _ in range(60):
        accumulator = Accumulator(plain_config(alpha=alpha, consecutive=1,
                                               scale_by_scatter=False))
        for u in feed(accumulator, [fake_fit(rng=rng) for _ in range(30)]):
            tested += u.tested
            exceeded += u.exceeded
    rate = exceeded / tested
    low, high = scipy.stats.binom.interval(0.999, tested, alpha)
    assert low / tested <= rate <= high / tested, rate


def test_one_driver_gives_no_change_and_a_switch_is_detected():
    rng = np.random.default_rng(7)
    other = dict(TRUTH, K_p=3.0, K_c=22.0, T_I=0.4, T_L=1.2)     # a different driver
    for _ in range(20):
        accumulator = Accumulator(plain_config())
        updates = feed(accumulator, [fake_fit(rng=rng) for _ in range(60)], hop_s=5.0)
        assert not any(u.change for u in updates)
        assert accumulator.changes == 0
    detected = []
    for _ in range(20):
        accumulator = Accumulator(plain_config())
        fits = [fake_fit(rng=rng) for _ in range(40)] + [fake_fit(other, rng=rng)
                                                         for _ in range(40)]
        updates = feed(accumulator, fits, hop_s=30.0)
        changes = [k for k, u in enumerate(updates) if u.change]
        assert len(changes) == 1
        detected.append(changes[0] - 40)
        final = updates[-1].profile
        # the pool restarted: after the change it holds the new driver only
        assert final.windows == 80 - changes[0] - 1
        assert final.stint_start_s == pytest.approx(40 * 30.0 - 0.01)
        for name in ('K_p', 'T_I'):
            assert abs(final.values[name] / other[name] - 1) < 4 * final.std[name] / \
                final.values[name]
    assert max(detected) == 1          # two consecutive exceedances: the second new window


def test_forgetting_bounds_the_information_and_follows_a_drift():
    rng = np.random.default_rng(8)
    tau = 120.0
    accumulator = Accumulator(plain_config(forgetting_s=tau, alpha=1e-6))
    fits = []
    for k in range(60):                                 # 30 minutes, T_I drifts by +50 %
        truth = dict(TRUTH, T_I=TRUTH['T_I'] * (1 + 0.5 * k / 59))
        fits.append(fake_fit(truth, rng=rng))
    updates = feed(accumulator, fits)
    profile = updates[-1].profile
    # effective data: a geometric series of 30 s windows decaying by exp(-30/tau) per window
    limit = 29.99 / (1 - math.exp(-30.0 / tau))
    assert profile.effective_s == pytest.approx(limit, rel=0.05)
    assert profile.data_s == pytest.approx(60 * 29.99)
    assert not any(u.change for u in updates)
    # it follows the drift (within its stated error plus the lag of a tau-long memory)
    final_truth = TRUTH['T_I'] * 1.5
    assert abs(profile.values['T_I'] / final_truth - 1) < 0.12
    never = feed(Accumulator(plain_config(alpha=1e-6)), fits)[-1].profile
    assert abs(never.values['T_I'] / final_truth - 1) > 0.15      # without: the drive's mean


def test_systematic_floor_and_quantities_no_window_determined():
    rng = np.random.default_rng(12)
    fits = [fake_fit(rng=rng) for _ in range(20)]
    plain = feed(Accumulator(plain_config()), fits)[-1].profile
    floored = feed(Accumulator(AccumulatorConfig(linear=(), systematic=0.05)), fits)[-1].profile
    for name in SIMPLIFIED_PARAMETER_NAMES:
        assert floored.values[name] == plain.values[name]
        expected = math.hypot(plain.std[name] / plain.values[name], 0.05)
        assert floored.std[name] / floored.values[name] == pytest.approx(expected, rel=1e-9)
    assert all(plain.determined.values())
    # tau_p known to 40 % in every window: pooling 20 of them does not narrow it below 40 %
    loose = LOG_COV.copy()
    loose[4, :] *= 0.4 / RELATIVE[4]
    loose[:, 4] *= 0.4 / RELATIVE[4]
    fits = [fake_fit(rng=rng, log_cov=loose) for _ in range(20)]
    profile = feed(Accumulator(plain_config(alpha=1e-12)),
                   fits)[-1].profile
    assert not profile.determined['tau_p'] and profile.determined['T_I']
    assert profile.std['tau_p'] / profile.values['tau_p'] == pytest.approx(0.4, rel=0.01)
    assert profile.std['T_I'] / profile.values['T_I'] < RELATIVE[2] / 3


def test_the_delay_is_pooled_as_a_value():
    """tau_p known to +-30 ms whatever its value (the profile likelihood's range).

    As a log its information would grow with the estimate (1 / relative
    error squared): the pool would favour long delays.  As a value it is
    unbiased.
    """
    rng = np.random.default_rng(9)
    absolute = 0.03                    # [s]
    means = {(): [], ('tau_p',): []}
    for _ in range(200):
        fits = []
        for _ in range(8):
            f = fake_fit(rng=rng)
            tau = max(1e-6, TRUTH['tau_p'] + absolute * rng.standard_normal())
            f.parameters = dict(f.parameters, tau_p=tau)
            f.std = dict(f.std, tau_p=absolute)
            cov = LOG_COV.copy()
            cov[4, :] = cov[:, 4] = 0.0
            cov[4, 4] = (absolute / tau) ** 2
            f.uncertainty.log_covariance = cov
            fits.append(f)
        for linear in means:
            accumulator = Accumulator(AccumulatorConfig(linear=linear, alpha=1e-12))
            means[linear].append(feed(accumulator, fits)[-1].profile.values['tau_p'])
    as_value = np.mean(means[('tau_p',)])
    as_log = np.mean(means[()])
    stated = absolute / math.sqrt(8) / math.sqrt(200)
    assert abs(as_value - TRUTH['tau_p']) < 4 * stated
    assert as_log - TRUTH['tau_p'] > 0.01         # +10 ms and more: long delays favoured


@pytest.fixture(scope='module')
def real_fit():
    drive, _ = remnant_drive('smooth', 0.15, duration=30.0, seed=3)
    return fit(drive, FitSettings(population=30, generations=4))


def test_window_information_of_a_full_model_fit(real_fit):
    info = window_information(real_fit, 0.0, real_fit.duration)
    assert info.names == quantity_names('full')
    stated = {c['name']: (c['value'], c['std']) for c in real_fit.combinations}
    stated.update({n: (real_fit.parameters[n], real_fit.std[n]) for n in ('T_I', 'T_L', 'tau_p')})
    for i, name in enumerate(info.names):
        value, std = stated[name]
        if name in ('T_I', 'T_L', 'tau_p'):             # pooled as values [s]
            assert info.linear[i] and info.coordinates[i] == pytest.approx(value)
            assert math.sqrt(info.covariance[i, i]) == pytest.approx(std, rel=1e-9)
            continue
        assert info.coordinates[i] == pytest.approx(math.log(value))
        assert math.sqrt(info.covariance[i, i]) == pytest.approx(std / value, rel=1e-9)
    assert np.linalg.eigvalsh(info.covariance).min() > 0
    # the gains' errors are correlated (a common G): the projection keeps that
    corr = info.covariance[0, 1] / math.sqrt(info.covariance[0, 0] * info.covariance[1, 1])
    assert abs(corr) > 0.1
    accumulator = Accumulator()
    update = accumulator.add(real_fit, 0.0, real_fit.duration, reason=real_fit.refusal)
    assert update.pooled == (real_fit.refusal is None
                             or real_fit.refusal.startswith(NOT_DETERMINED_PREFIX))


def test_a_block_counts_with_its_own_fit_instead_of_its_windows():
    """Blocks: contiguous windows count with the fit of their data; a block closes at block_s."""
    rng = np.random.default_rng(7)
    names = SIMPLIFIED_PARAMETER_NAMES
    accumulator = Accumulator(plain_config(scale_by_scatter=False, block_s=90.0))
    windows = [fake_fit(rng=rng) for _ in range(5)]
    assert accumulator.block_due() is None
    feed(accumulator, windows[:1])
    assert accumulator.block_due() is None          # one window: its own fit is the block's
    feed(accumulator, windows[1:2], t0=30.0)
    span = accumulator.block_due()
    assert span == pytest.approx((0.0, 59.99))
    # a fit of the block's 60 s, half the one window's variance, elsewhere than its windows
    block = dict(TRUTH, T_I=0.63)
    assert not accumulator.add_block(fake_fit(block, scale=0.7), 30.0, 59.99)   # not the block
    assert not accumulator.add_block(fake_fit(block, refusal='VAF too low'), *span,
                                     reason='VAF too low')
    assert accumulator.add_block(fake_fit(block, scale=0.7), *span)
    assert accumulator.block_due() is None
    profile = accumulator.profile
    assert profile.values['T_I'] == pytest.approx(0.63) and profile.block_fits == 1
    np.testing.assert_allclose(profile.log_covariance, LOG_COV * 0.49, rtol=1e-8, atol=1e-15)
    assert profile.windows == 2 and profile.data_s == pytest.approx(2 * 29.99)
    # the third window joins the block (90 s): the last block fit and the window, until the
    # block is refitted
    feed(accumulator, windows[2:3], t0=60.0)
    assert accumulator.block_due() == pytest.approx((0.0, 89.99))
    logs3 = np.log([windows[2].parameters[n] for n in names])
    logs_block = np.log([block[n] for n in names])
    expected = np.linalg.solve(np.linalg.inv(LOG_COV * 0.49) + np.linalg.inv(LOG_COV),
                               np.linalg.inv(LOG_COV * 0.49) @ logs_block
                               + np.linalg.inv(LOG_COV) @ logs3)
    got = np.log([accumulator.profile.values[n] for n in names])
    np.testing.assert_allclose(got, expected, rtol=1e-10)
    assert accumulator.add_block(fake_fit(block, scale=0.6), 0.0, 89.99)
    # the fourth would make it 120 s: the block closes with its fit, a new one begins, and is
    # held back until it holds half of block_s
    feed(accumulator, windows[3:4], t0=90.0)
    assert accumulator.block_due() is None
    held = accumulator.profile
    assert held.values['T_I'] == pytest.approx(0.63) and held.windows == 3
    assert held.end_s == pytest.approx(89.99) and held.data_s == pytest.approx(3 * 29.99)
    feed(accumulator, windows[4:5], t0=120.0)
    assert accumulator.block_due() == pytest.approx((90.0, 149.99))
    # 60 s >= 45 s: the new block counts, with its windows while it has no fit
    info = np.linalg.inv(LOG_COV * 0.36) + 2 * np.linalg.inv(LOG_COV)
    logs4 = sum(np.log([w.parameters[n] for n in names]) for w in windows[3:5])
    expected = np.linalg.solve(info, np.linalg.inv(LOG_COV * 0.36) @ logs_block
                               + np.linalg.inv(LOG_COV) @ logs4)
    got = np.log([accumulator.profile.values[n] for n in names])
    np.testing.assert_allclose(got, expected, rtol=1e-10)
    assert accumulator.profile.windows == 5 and accumulator.profile.block_fits == 1


def test_a_gap_starts_a_new_block_and_a_change_empties_it():
    rng = np.random.default_rng(8)
    accumulator = Accumulator(plain_config(block_s=300.0))
    feed(accumulator, [fake_fit(rng=rng) for _ in range(2)])
    assert accumulator.block_due() == pytest.approx((0.0, 59.99))
    feed(accumulator, [fake_fit(rng=rng)], t0=65.0)     # 5 s of the drive missing
    assert accumulator.block_due() is None and accumulator.block_start_s == pytest.approx(65.0)
    accumulator.reset()
    assert accumulator.block_due() is None and math.isnan(accumulator.block_start_s)
    with pytest.raises(ValueError):
        AccumulatorConfig(block_s=-1.0)


def test_a_window_far_from_the_pool_announces_a_change_at_once():
    """A p-value below strong_alpha (1e-8 by default) announces at once; 0: two are needed."""
    rng = np.random.default_rng(11)
    other = dict(TRUTH, K_p=4.0, K_c=30.0, T_I=0.3, T_L=1.0)
    assert AccumulatorConfig().strong == pytest.approx(1e-8)
    assert AccumulatorConfig(strong_alpha=0.0).strong == 0.0
    assert AccumulatorConfig(alpha=1e-6).strong == pytest.approx(1e-12)
    for strong_alpha, first_change in ((1e-8, 0), (0.0, 1)):
        accumulator = Accumulator(plain_config(strong_alpha=strong_alpha))
        feed(accumulator, [fake_fit(rng=rng) for _ in range(6)])
        updates = feed(accumulator, [fake_fit(other, rng=rng) for _ in range(2)], t0=180.0)
        assert updates[0].p_value < 1e-8
        assert [u.change for u in updates].index(True) == first_change
    with pytest.raises(ValueError):
        AccumulatorConfig(strong_alpha=1.0)


def test_with_blocks_windows_are_tested_against_the_windows_pool():
    """A block fit moves the profile, not the change test: the same statistic as without blocks."""
    rng = np.random.default_rng(14)
    windows = [fake_fit(rng=rng) for _ in range(4)]
    blocks = Accumulator(plain_config(block_s=300.0))
    plain = Accumulator(plain_config())
    feed(blocks, windows[:3])
    feed(plain, windows[:3])
    # a block fit far from its windows and narrow (2x the gains, a tenth of their sigma)
    far = dict(TRUTH, K_p=2 * TRUTH['K_p'], K_c=2 * TRUTH['K_c'])
    assert blocks.add_block(fake_fit(far, scale=0.1), *blocks.block_due())
    assert blocks.profile.values['K_p'] == pytest.approx(2 * TRUTH['K_p'], rel=0.05)
    with_blocks = feed(blocks, windows[3:], t0=90.0)[0]
    without = feed(plain, windows[3:], t0=90.0)[0]
    assert with_blocks.tested and not with_blocks.exceeded
    assert with_blocks.statistic == pytest.approx(without.statistic, rel=1e-12)
    assert with_blocks.dof == without.dof


# ---------------------------------------------------------------------------- the score test

def test_score_test_config_is_validated():
    with pytest.raises(ValueError, match='change_test'):
        AccumulatorConfig(change_test='fit')
    with pytest.raises(ValueError, match='score_alpha'):
        AccumulatorConfig(score_alpha=0.0)
    with pytest.raises(ValueError, match='score_consecutive'):
        AccumulatorConfig(score_consecutive=0)
    with pytest.raises(ValueError, match='score_tail_s'):
        AccumulatorConfig(score_tail_s=-1.0)
    with pytest.raises(ValueError, match='score_min_pool_s'):
        AccumulatorConfig(score_min_pool_s=-1.0)
    with pytest.raises(ValueError, match='score_min_pool_s'):
        AccumulatorConfig(score_min_pool_s=math.inf)
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(ValueError, match='score_inflation'):
            AccumulatorConfig(score_inflation=bad)


def test_the_score_inflation_scales_the_new_data_s_own_covariance():
    """The statistic delta' (c I^-1 + C_pool)^-1 delta: 1/c of the plain one without a pool."""
    from steer_estimator.accumulate import score_statistic
    from steer_estimator.closed_loop import NoiseModel, PoolScore
    names = quantity_names('simplified')
    information = np.linalg.inv(LOG_COV)
    shift = 2.0 * RELATIVE
    score = PoolScore(names, information @ shift, information, 1.0, 2000, NoiseModel())
    values = dict(TRUTH)
    plain, dof = score_statistic(score, values, np.diag(np.full(5, 1e-300)), ())
    assert dof == 5 and plain == pytest.approx(shift @ information @ shift, rel=1e-9)
    inflated, _ = score_statistic(score, values, np.diag(np.full(5, 1e-300)), (), inflation=1.5)
    assert inflated == pytest.approx(plain / 1.5, rel=1e-9)
    pool = 0.5 * LOG_COV
    a, _ = score_statistic(score, values, pool, ())
    b, _ = score_statistic(score, values, pool, (), inflation=1.5)
    assert a == pytest.approx(shift @ np.linalg.solve(LOG_COV + pool, shift), rel=1e-9)
    assert b == pytest.approx(shift @ np.linalg.solve(1.5 * LOG_COV + pool, shift), rel=1e-9)
    assert b < min(a, plain / 1.5) and a < plain
    # the accumulator uses its config's inflation (1.5 by default)
    assert AccumulatorConfig().score_inflation == 1.5


def _pool_quantities(spec, speed):
    from steer_model.parameters import identifiable_combinations
    values = dict(spec.values)
    values.update(identifiable_combinations(spec.values, speed))
    return {n: float(values[n]) for n in quantity_names('full')}


def _pool_covariance(values, relative=0.03):
    """Return a pool known to ``relative`` (one sigma) in the accumulator's coordinates."""
    linear = AccumulatorConfig().linear
    unit = np.array([values[n] if n in linear else 1.0 for n in quantity_names('full')])
    return np.diag((relative * unit) ** 2)


def test_the_score_statistic_is_chi_square_sized_on_one_driver_and_large_after_a_switch():
    """The score of 20 s of data at the driver's own profile is chi-square sized, another's is not.

    No fit: the window's residual at the pool's parameters, whitened by the pool's
    noise model (the AR polynomial of another window of the pool's driver there, as
    the online core keeps it), against the pool's covariance.  Six windows of
    ``smooth`` at its own (known) profile stay below chi2.ppf(1 - 1e-4) and are
    chi-square sized on average; ``tight``'s windows at ``smooth``'s profile are far
    beyond (p < 1e-8).  With the AR polynomial re-fitted to the new residual instead,
    another driver's misfit is whitened away (p 1e-2 .. 1e-5 here).
    """
    from steer_estimator.accumulate import score_statistic
    from steer_estimator.estimation import pool_score
    from steer_estimator.online import OnlineConfig
    from steer_model.profiles import get_driver
    settings = OnlineConfig().fit_settings
    smooth = get_driver('smooth')
    reference, _ = remnant_drive('smooth', 0.15, duration=30.0, seed=39, sensors=True)
    values = _pool_quantities(smooth, float(np.mean(reference.speed)))
    noise = pool_score(reference, settings, values, (None,))[0].noise
    assert noise.order == settings.noise_order
    own, alien, refitted = [], [], []
    for seed in range(6):
        for name, into in (('smooth', own), ('tight', alien)):
            drive, _ = remnant_drive(name, 0.15, duration=30.0, seed=40 + seed, sensors=True)
            score = pool_score(drive, settings, values, (20.0,), noise=noise)[0]
            assert score.samples == 1900 and score.noise.coefficients == noise.coefficients
            statistic, dof = score_statistic(score, values, _pool_covariance(values))
            assert dof == 6, (name, seed)
            into.append(statistic)
            if name == 'tight':
                score = pool_score(drive, settings, values, (20.0,))[0]
                refitted.append(score_statistic(score, values, _pool_covariance(values))[0])
    for statistic in own:
        assert scipy.stats.chi2.sf(statistic, 6) > 1e-4
    assert 0.3 < np.mean(own) / 6 < 3.0, own
    for statistic in alien:
        assert scipy.stats.chi2.sf(statistic, 6) < 1e-8
    assert np.median(refitted) < 0.2 * np.median(alien)


def test_the_accumulator_announces_a_change_from_the_score():
    """With change_test='score' the window's score, not its fit, decides (one exceedance)."""
    from steer_estimator.closed_loop import NoiseModel, PoolScore
    accumulator = Accumulator(plain_config(change_test='score'))
    names = quantity_names('simplified')
    rng = np.random.default_rng(5)
    feed(accumulator, [fake_fit(rng=rng) for _ in range(4)])
    values, covariance = accumulator.score_point()
    assert set(values) == set(names)
    information = np.linalg.inv(LOG_COV)

    def score(shift):
        # the score of data whose optimum is ``shift`` (logs) from the pool: I shift
        return PoolScore(names, information @ shift, information, 1.0, 2000, NoiseModel())

    start = 4 * 30.0
    quiet = accumulator.add(fake_fit(rng=rng), start, start + 29.99,
                            score=score(np.zeros(len(names))))
    assert quiet.tested and not quiet.exceeded and quiet.statistic == pytest.approx(0.0)
    # a window whose fit is far off but whose score is quiet: no exceedance
    off = accumulator.add(fake_fit(dict(TRUTH, K_p=6.0)), start + 30, start + 59.99,
                          score=score(0.1 * RELATIVE * rng.standard_normal(len(names))))
    assert off.tested and not off.exceeded and not off.change
    # the score of another driver: a change at once (score_consecutive 1)
    shift = np.log([3.0, 3.0, 0.4, 0.4, 1.0])
    loud = accumulator.add(fake_fit(rng=rng), start + 60, start + 89.99, score=score(shift))
    assert loud.exceeded and loud.change and loud.dof == len(names)
    # without a score such a window is not tested
    fresh = Accumulator(plain_config(change_test='score'))
    feed(fresh, [fake_fit(rng=rng) for _ in range(2)])
    assert not fresh.add(fake_fit(dict(TRUTH, K_p=6.0)), 60.0, 89.99).tested


def test_a_young_pool_is_tested_by_the_windows_fits_until_score_min_pool_s():
    """Until the pool holds score_min_pool_s of data the window rule decides, then the score."""
    from steer_estimator.closed_loop import NoiseModel, PoolScore
    names = quantity_names('simplified')
    information = np.linalg.inv(LOG_COV)
    far = PoolScore(names, information @ np.log([3.0, 3.0, 0.4, 0.4, 1.0]), information, 1.0,
                    2000, NoiseModel())
    rng = np.random.default_rng(8)
    accumulator = Accumulator(plain_config(change_test='score'))
    assert accumulator.config.score_min_pool_s == 60.0
    assert not accumulator.score_speaks
    feed(accumulator, [fake_fit(rng=rng)])
    assert not accumulator.score_speaks            # 30 s pooled
    # a young pool: a loud score is not heard, the window's fit (consistent) passes
    young = accumulator.add(fake_fit(rng=rng), 30.0, 59.99, score=far)
    assert young.tested and young.test == 'window' and not young.exceeded and young.pooled
    assert accumulator.score_speaks                # 60 s pooled (to 1 %)
    loud = accumulator.add(fake_fit(rng=rng), 60.0, 89.99, score=far)
    assert loud.test == 'score' and loud.exceeded and loud.change
    # after the change the new stint is young again: the window rule, two in a row
    feed(accumulator, [fake_fit(rng=rng)], t0=90.0)
    assert not accumulator.score_speaks
    off = [accumulator.add(fake_fit(dict(TRUTH, K_p=4.0)), 120.0 + 30 * k, 149.99 + 30 * k,
                           score=far) for k in range(2)]       # p ~ 5e-5: not strong
    assert [h.test for h in off] == ['window', 'window']
    assert [h.exceeded for h in off] == [True, True] and [h.change for h in off] == [False, True]
    # score_min_pool_s 0: the score from the first pooled window
    eager = Accumulator(plain_config(change_test='score', score_min_pool_s=0.0))
    feed(eager, [fake_fit(rng=rng)])
    assert eager.score_speaks
    assert eager.add(fake_fit(rng=rng), 30.0, 59.99, score=far).change
    # the window rule never asks for a score
    assert not Accumulator(plain_config()).score_speaks


def test_the_online_core_runs_the_score_test():
    """Run the online core with change_test='score': windows tested by their score, a switch found.

    ``smooth`` for 90 s, then ``tight`` (two drives joined, as bench/accumulate_mc.py's
    switch drives): the windows of one driver are tested (6 quantities) and pass, a change
    is announced within 30 s after the switch and none before.
    """
    from steer_estimator.online import OnlineConfig
    from steer_estimator.track import track
    from steer_model.io import SignalTable
    a, _ = remnant_drive('smooth', 0.15, duration=90.0, seed=11, sensors=True)
    b, _ = remnant_drive('tight', 0.15, duration=60.0, seed=12, sensors=True)
    names = ('curvature', 'lateral_error', 'torque', 'wheel_angle', 'speed', 'yaw_rate',
             'heading_error', 'lateral_acceleration')
    columns = {n: np.concatenate([getattr(a, n), getattr(b, n)]) for n in names}
    dt = float(a.t[1] - a.t[0])
    drive = SignalTable(np.concatenate([a.t, b.t + a.t[-1] + dt]), **columns)
    switch = float(a.t[-1] + dt)
    config = OnlineConfig(change_test='score', hop_s=10.0, block_s=0.0, population=30,
                          generations=5)
    assert config.accumulator_config.change_test == 'score'
    rows = [r for r in track(drive, config) if r['kind'] == 'accumulated']
    before = [r for r in rows if r['t_end'] < switch]
    tested = [r for r in before if r['dof'] > 0]
    assert len(tested) >= 4 and all(r['statistic'] < r['threshold'] for r in tested)
    # the score speaks once the pool holds 60 s (score_min_pool_s; the window rule before):
    # every quantity the pool informs, at score_alpha
    scored = [r for r in tested if r['t_end'] > 65.0]
    assert len(scored) >= 2
    assert all(r['dof'] == 6 and r['threshold'] == pytest.approx(scipy.stats.chi2.ppf(1 - 1e-4, 6))
               for r in scored)
    assert not any(r['change'] for r in before)
    changes = [r['t_end'] - switch for r in rows if r['change']]
    assert changes and 0 < changes[0] <= 30.0, changes


def test_a_quantity_the_pool_has_no_value_for_keeps_the_window_s_flagged_not_determined(
        real_fit):
    # soak run 10: in tight's stints no window informed tau_p (its delay at the engine's
    # floor), the published profile said tau_p = nan and the controller kept the previous
    # driver's profile for minutes
    import dataclasses
    from steer_estimator.online import ProfileRecord
    window = types.SimpleNamespace(start_ns=0, end_ns=29_990_000_000, sample_count=3000)
    record = ProfileRecord.from_result(real_fit, window)
    hop = Accumulator(AccumulatorConfig()).add(real_fit, 0.0, 29.99)
    pooled = hop.profile
    hole = dataclasses.replace(pooled, values=dict(pooled.values, tau_p=math.nan),
                               std=dict(pooled.std, tau_p=math.nan))
    published = record.accumulated(dataclasses.replace(hop, profile=hole))
    names = list(published.parameter_names)
    values = dict(zip(names, published.values))
    determined = dict(zip(names, published.determined))
    assert values['tau_p'] == real_fit.parameters['tau_p'] and not determined['tau_p']
    assert dict(zip(names, published.standard_errors))['tau_p'] == \
        dict(zip(names, record.standard_errors))['tau_p']
    assert values['T_I'] == pooled.values['T_I']
    assert determined['T_I'] == dict(zip(names, record.determined))['T_I']
    assert np.all(np.isfinite(published.values))
    # with the value pooled, it is the pool's
    whole = record.accumulated(hop)
    assert dict(zip(names, whole.values))['tau_p'] == pooled.values['tau_p']
