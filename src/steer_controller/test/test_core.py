"""The controller core without ROS: it drives like its driver, and every safety rule holds."""

import json
import math

import numpy as np
import pytest
from steer_model.datasets import remnant_drive

from steer_controller import (ControllerSettings, HumanLikeController, Profile, ProfileError,
                              check_assist, check_profile, load_profile, profile_from_document,
                              profile_from_text, shared_authority_limit)

DRIVER = 'smooth'


def test_an_unstable_profile_is_refused_and_the_last_good_one_kept():
    controller = HumanLikeController(ControllerSettings(), profile_from_text(DRIVER))
    thesis = profile_from_text('table-2-2')          # not closed-loop stable
    reason = controller.set_profile(thesis)
    assert reason is not None and 'does not keep the lane' in reason
    assert controller.profile.source == DRIVER
    assert controller.counters['profiles_refused'] == 1
    assert 'does not keep the lane' in check_profile(thesis)
    with pytest.raises(ValueError, match='does not keep the lane'):
        HumanLikeController(ControllerSettings(), thesis)


def test_a_profile_with_a_non_finite_parameter_is_refused_naming_it():
    import dataclasses
    good = profile_from_text(DRIVER)
    broken = dataclasses.replace(good, parameters=dict(good.parameters, tau_p=math.nan))
    assert check_profile(broken) == 'the profile has non-finite parameters: tau_p'
    controller = HumanLikeController(ControllerSettings(), good)
    assert 'non-finite parameters: tau_p' in controller.set_profile(broken)
    assert controller.profile is good


def test_shared_control_is_refused_where_driver_and_assist_together_are_unstable():
    stiff = profile_from_text('stiff')
    unstable_from = shared_authority_limit(stiff)                 # stability alone
    # stiff alone is stable; with (1 + authority) times its torque, no longer above ~0.55
    assert 0.3 <= unstable_from < 0.8
    assert check_profile(stiff) is None
    assert check_profile(stiff, authority=unstable_from) is None
    reason = check_profile(stiff, authority=unstable_from + 0.1)
    assert 'do not keep the lane stably' in reason
    assert f'acceptable up to authority {unstable_from:.3g}' in reason
    # and well before that the loop is lightly damped
    limit = shared_authority_limit(stiff, min_damping=0.04)
    assert 0.1 <= limit < unstable_from
    reason = check_profile(stiff, authority=unstable_from, min_damping=0.04)
    assert 'lightly damped' in reason and f'acceptable up to authority {limit:.3g}' in reason
    assert 'lightly damped' in check_profile(stiff, min_damping=0.5)   # alone, too
    assert shared_authority_limit(profile_from_text('relaxed'), min_damping=0.04) == 1.0
    # a profile, a change of authority, a change of mode: each checked in shared mode
    high = ControllerSettings(mode='shared', authority=limit + 0.2)
    assert high.min_damping == 0.04
    controller = HumanLikeController(high)
    assert 'together are lightly damped' in controller.set_profile(stiff)
    assert controller.profile is None and controller.counters['profiles_refused'] == 1
    with pytest.raises(ValueError, match='acceptable up to authority'):
        HumanLikeController(high, stiff)
    automated = ControllerSettings(mode='automated')          # hands off: the profile alone
    controller = HumanLikeController(automated, stiff)
    assert controller.authority_limit == limit
    reason = controller.reconfigure(high)
    assert reason is not None and controller.settings == automated   # nothing changed
    assert controller.last_refusal == reason
    assert controller.reconfigure(high.replace(authority=limit)) is None
    assert controller.settings.authority == limit
    # without the damping requirement the same authority is only checked for stability
    assert controller.reconfigure(high.replace(min_damping=0.0)) is None
    assert controller.authority_limit == unstable_from
    # a new profile together with new settings: the new one is what is checked
    assert controller.reconfigure(high, profile_from_text('relaxed')) is None
    assert controller.profile.source == 'relaxed' and controller.settings == high
    assert controller.authority_limit == 1.0
    assert 'together' in controller.reconfigure(high, stiff)
    assert controller.profile.source == 'relaxed'
    assert math.isnan(HumanLikeController(high).authority_limit)


def test_a_refused_estimate_that_the_kept_profile_does_not_suit_fades_the_assist():
    # the assist runs smooth's profile; the estimator then says the driver is stiff-like.
    # stiff is refused at authority 0.6 (its own shared loop), and stiff's loop with
    # smooth's assist is lightly damped above 0.5: the assist must not go on
    smooth, stiff = profile_from_text('smooth'), profile_from_text('stiff')
    stiff = stiff._replace_stamp(3.0)
    assert check_assist(stiff, smooth, authority=0.5, min_damping=0.04) is None
    reason = check_assist(stiff, smooth, authority=0.6, min_damping=0.04)
    assert 'stiff of 3.00 s' in reason and 'assist of smooth' in reason
    assert 'lightly damped' in reason and 'acceptable up to authority 0.5' in reason
    assert check_assist(stiff, stiff, authority=0.0) is None                  # no assist
    assert check_assist(profile_from_text('table-2-2'), smooth, authority=0.6) is None
    settings = ControllerSettings(mode='shared', authority=0.6, fade_s=0.2)
    controller = HumanLikeController(settings, smooth)
    run, _ = remnant_drive('stiff', 0.1, 0.0, duration=8.0, seed=4)

    def steps(first, last):
        return [controller.step(run.t[k], run.curvature[k], run.lateral_error[k],
                                run.wheel_angle[k]) for k in range(first, last)]

    assert steps(0, 100)[-1].gain == 1.0
    assert 'together are lightly damped' in controller.set_profile(stiff)
    assert controller.profile is smooth and controller.mismatch == reason
    assert controller.counters['mismatch_fades'] == 1
    faded = steps(100, 200)
    assert faded[-1].gain == 0.0 and faded[-1].assist_torque == 0.0
    assert faded[-1].reason == reason and math.isfinite(faded[-1].driver_torque)
    # the same estimate again: still faded, counted once
    controller.set_profile(stiff)
    assert controller.counters['mismatch_fades'] == 1 and controller.mismatch
    # a lower authority at which the pair is acceptable: the assist fades in again
    assert controller.reconfigure(settings.replace(authority=0.5)) is None
    assert controller.mismatch == '' and steps(200, 300)[-1].gain == 1.0
    # back up: the newest estimate is remembered, and refused the same way
    assert controller.reconfigure(settings) is None
    assert controller.mismatch == reason and controller.counters['mismatch_fades'] == 2
    assert steps(300, 400)[-1].gain == 0.0
    # an accepted profile ends it
    assert controller.set_profile(profile_from_text('relaxed')) is None
    assert controller.mismatch == '' and steps(400, 500)[-1].gain == 1.0
    # a refused profile whose driver fails alone is not blamed on the assist
    assert 'does not keep the lane' in controller.set_profile(profile_from_text('table-2-2'))
    assert controller.mismatch == '' and steps(500, 600)[-1].gain == 1.0


def test_profile_changes_are_blended_not_stepped():
    settings = ControllerSettings(mode='automated', blend_s=1.0, max_torque=50,
                                  max_torque_rate=1e4, fade_s=0.0)
    run, _ = remnant_drive('tight', 0.0, 0.0, duration=10.0, seed=1)
    switched = HumanLikeController(settings, profile_from_text('smooth'))
    only_old = HumanLikeController(settings, profile_from_text('smooth'))
    only_new = HumanLikeController(settings, profile_from_text('stiff'))
    outputs = {name: [] for name in ('switched', 'old', 'new')}
    for k in range(len(run)):
        if k == 300:
            assert switched.set_profile(profile_from_text('stiff')) is None
        args = (run.t[k], run.curvature[k], run.lateral_error[k], run.wheel_angle[k])
        outputs['switched'].append(switched.step(*args).assist_torque)
        outputs['old'].append(only_old.step(*args).assist_torque)
        outputs['new'].append(only_new.step(*args).assist_torque)
    switched_t, old, new = (np.array(outputs[n]) for n in ('switched', 'old', 'new'))
    np.testing.assert_allclose(switched_t[:300], old[:300])
    # halfway through the blend: halfway between the two
    k = 350
    np.testing.assert_allclose(switched_t[k], 0.51 * new[k] + 0.49 * old[k], rtol=1e-6)
    # after the blend: the new profile's torque (its model started at steady state)
    assert abs(switched_t[600] - new[600]) < 0.05 * np.std(new)
    # no step at the switch: the largest jump is the signal's own
    assert np.max(np.abs(np.diff(switched_t[295:310]))) < 3 * np.max(np.abs(np.diff(old)))


def test_stale_profile_fades_the_assist_to_zero():
    settings = ControllerSettings(mode='automated', profile_timeout_s=2.0, fade_s=0.5)
    profile = profile_from_text(DRIVER)
    profile = profile._replace_stamp(0.0)
    controller = HumanLikeController(settings, profile)
    run, _ = remnant_drive(DRIVER, 0.0, 0.0, duration=5.0, seed=2)
    outputs = [controller.step(t, c, e, w) for t, c, e, w in
               zip(run.t, run.curvature, run.lateral_error, run.wheel_angle)]
    gains = np.array([o.gain for o in outputs])
    assert gains[150] == 1.0                              # faded in, profile fresh
    assert gains[-1] == 0.0 and outputs[-1].assist_torque == 0.0
    assert 'profile stale' in outputs[-1].reason
    # the fade is gradual: about fade_s from 1 to 0
    fading = np.flatnonzero((gains > 0) & (gains < 1) & (np.arange(gains.size) > 150))
    assert 40 <= fading.size <= 60


def test_bad_inputs_and_time_jumps_never_reach_the_output():
    controller = HumanLikeController(ControllerSettings(mode='automated', fade_s=0.1),
                                     profile_from_text(DRIVER))
    run, _ = remnant_drive(DRIVER, 0.0, 0.0, duration=6.0, seed=4)
    samples = list(zip(run.t, run.curvature, run.lateral_error, run.wheel_angle))
    outputs = []
    for k, (t, c, e, w) in enumerate(samples):
        if k == 200:
            e = math.nan
        if k == 201:
            w = math.inf
        if k >= 300:
            t = t - 2.5                               # time went back 2.5 s (a restart)
        if k >= 450:
            t = t + 1.0                               # then a gap of a second
        outputs.append(controller.step(t, c, e, w))
    assist = np.array([o.assist_torque for o in outputs])
    assert np.all(np.isfinite(assist))
    assert controller.counters['nonfinite'] == 2
    assert controller.counters['time_jumps'] == 1 and controller.counters['gaps'] == 1
    # after each restart the assist fades in again from zero
    assert outputs[300].gain == 0.0 or outputs[300].gain < 0.2
    # the silence of the inputs: idle() fades to zero
    for _ in range(30):
        quiet = controller.idle()
    assert quiet.assist_torque == 0.0 and quiet.gain == 0.0


def test_settings_are_validated():
    with pytest.raises(ValueError, match='unknown mode'):
        ControllerSettings(mode='auto')
    with pytest.raises(ValueError, match='authority'):
        ControllerSettings(authority=1.5)
    with pytest.raises(ValueError, match='max_torque'):
        ControllerSettings(max_torque=0.0)
    with pytest.raises(ValueError, match='finite'):
        ControllerSettings(blend_s=math.nan)
    assert ControllerSettings(mode='automated').gain == 1.0
    assert ControllerSettings(mode='shared', authority=0.3).gain == 0.3


def test_profiles_load_from_fit_json_driver_profile_yaml_and_names(tmp_path):
    fit = tmp_path / 'fit.json'
    fit.write_text(json.dumps({'method': 'closed-loop', 'model': 'full', 'parameters': {
        'K_p': 0.2, 'K_c': 1.7, 'T_I': 0.6, 'T_L': 2.2, 'tau_p': 0.07, 'K_r': 11.5,
        'K_t': 12.0}}))
    assert load_profile(str(fit)).parameters['K_t'] == 12.0
    lines = tmp_path / 'fits.jsonl'
    lines.write_text(fit.read_text() + '\n' + fit.read_text() + '\n')
    assert load_profile(str(lines)).model == 'full'
    echo = tmp_path / 'profile.yaml'
    echo.write_text('header:\n  stamp:\n    sec: 12\n    nanosec: 500000000\n'
                    'model: simplified\nparameter_names:\n- K_p\n- K_c\n- T_I\n- T_L\n'
                    '- tau_p\nvalues:\n- 0.11\n- 7.78\n- 2.96\n- 1.53\n- 0.001\n---\n')
    profile = load_profile(str(echo))
    assert profile.model == 'simplified' and profile.parameters['K_c'] == 7.78
    assert profile.vector().shape == (5,)
    with pytest.raises(ProfileError, match='needs K_c, T_I'):
        profile_from_document({'model': 'full', 'parameters': {'K_p': 1.0}})
    with pytest.raises(ProfileError, match='the fit failed'):
        profile_from_document({'input': 'x', 'error': 'too short'})
    with pytest.raises(ProfileError, match='cannot read'):
        load_profile(str(tmp_path / 'missing.json'))
    (tmp_path / 'empty.json').write_text('')
    with pytest.raises(ProfileError, match='empty'):
        load_profile(str(tmp_path / 'empty.json'))
    assert profile_from_text('K_p=0.6,K_c=8,T_I=0.37,T_L=1.15,tau_p=0.01,K_r=1.7,'
                             'K_t=8.6').model == 'full'


def test_a_driver_that_is_not_a_cybernetic_profile_is_refused_with_the_reason():
    with pytest.raises(ProfileError, match='not a cybernetic driver profile'):
        profile_from_text('salvucci-gray')
    assert 'unknown model' in check_profile(Profile('salvucci-gray', {'k_far': 1.0}))
    assert 'no value for K_c' in check_profile(Profile('full', {'K_p': 0.2}))
    controller = HumanLikeController(ControllerSettings())
    assert 'unknown model' in controller.set_profile(Profile('other', {}))
    assert controller.profile is None


def test_a_fit_the_estimator_refused_is_not_loaded(tmp_path):
    fit = tmp_path / 'refused.json'
    fit.write_text(json.dumps({'method': 'closed-loop', 'model': 'full', 'parameters': {
        'K_p': 0.2, 'K_c': 1.7, 'T_I': 0.6, 'T_L': 2.2, 'tau_p': 0.07, 'K_r': 11.5,
        'K_t': 12.0}, 'refusal': 'the window does not determine the driver'}))
    for load in (load_profile, profile_from_text):
        with pytest.raises(ProfileError, match='refused this fit as a profile: the window'):
            load(str(fit))
    with pytest.raises(ProfileError, match='refused'):
        profile_from_document(json.loads(fit.read_text()))


def test_duplicates_reordered_samples_and_bursts_are_skipped_not_a_restart():
    # the models step once per sample period: a duplicate, a sample delivered after a
    # younger one and the extra samples of a burst at 10x the rate are not stepped
    settings = ControllerSettings(mode='automated')
    run, _ = remnant_drive(DRIVER, 0.0, 0.0, duration=8.0, seed=4)
    rows = np.column_stack([run.t, run.curvature, run.lateral_error, run.wheel_angle])
    clean = HumanLikeController(settings, profile_from_text(DRIVER)).run(*rows.T)
    faulty = list(rows[:300]) + [rows[299]]                        # a duplicate
    faulty += [rows[301], rows[300]] + list(rows[302:400])          # two swapped
    for k in range(400, 500):                                       # a burst at 10x
        faulty += [rows[k] + (j / 10) * (rows[k + 1] - rows[k]) for j in range(10)]
    faulty += list(rows[500:])
    controller = HumanLikeController(settings, profile_from_text(DRIVER))
    outputs = controller.run(*np.array(faulty).T)
    assert controller.counters['time_jumps'] == 0 and controller.counters['gaps'] == 0
    assert controller.counters['skipped'] == 1 + 1 + 100 * 9
    assert min(o.gain for o in outputs[300:]) == 1.0                # never faded
    assert outputs[300].assist_torque == outputs[299].assist_torque  # held
    # the burst's stepped samples are half a step off the grid (interpolated values): after
    # it, the clean run's assist up to what the observer keeps of that (a few per cent)
    assist = np.array([o.assist_torque for o in outputs[-300:]])
    reference = np.array([o.assist_torque for o in clean[-300:]])
    assert np.max(np.abs(assist - reference)) < 0.05 * np.max(np.abs(reference))


def test_missing_samples_within_the_input_timeout_are_stepped_through():
    # a non-finite sample and 0.1 s without samples: the models step through the missing
    # samples with interpolated inputs and keep time with the vehicle (stepping the 0.1 s
    # as one sample left the assist 8 % of its peak off for good)
    settings = ControllerSettings(mode='automated')
    run, _ = remnant_drive(DRIVER, 0.0, 0.0, duration=15.0, seed=4)
    rows = np.column_stack([run.t, run.curvature, run.lateral_error, run.wheel_angle])
    clean = HumanLikeController(settings, profile_from_text(DRIVER)).run(*rows.T)
    faulty = rows.copy()
    faulty[300, 2] = math.nan
    faulty = np.delete(faulty, range(700, 710), axis=0)
    controller = HumanLikeController(settings, profile_from_text(DRIVER))
    outputs = controller.run(*faulty.T)
    assert controller.counters['gaps'] == 0 and controller.counters['nonfinite'] == 1
    assert controller.counters['interpolated'] == 1 + 10
    assist = np.array([o.assist_torque for o in outputs[-500:]])
    reference = np.array([o.assist_torque for o in clean[-500:]])
    assert np.max(np.abs(assist - reference)) < 0.01 * np.max(np.abs(reference))
