"""The controller at a measured speed: the model at it, and a profile of one speed kept to it."""

import numpy as np
from steer_controller import ControllerSettings, HumanLikeController, profile_from_text
from steer_controller.profile import Profile, profile_from_document
from steer_model.datasets import closed_loop_run
from steer_model.profiles import get_driver


def _drive(speed):
    return closed_loop_run('relaxed', 'curvy-road', 20.0, speed=speed)


def test_a_profile_of_one_speed_assists_only_near_it():
    # a fit at 25 m/s knows G*K_p, G*K_c at 25 m/s, not the driver at 15 m/s
    values = dict(get_driver('relaxed').values)
    one_speed = Profile('full', values, 'fit at 25 m/s', None, 25.0, False)
    for speed, fades in ((25.0, False), (24.0, False), (15.0, True)):
        run = _drive(speed)
        controller = HumanLikeController(ControllerSettings(mode='automated'), one_speed)
        outputs = controller.run(run.t, run.curvature, run.lateral_error, run.wheel_angle,
                                 np.full(len(run), speed))
        assists = np.array([o.assist_torque for o in outputs])
        if fades:
            assert np.all(assists == 0.0)
            assert controller.counters['speed_fades'] == 1
            assert 'holds at 25 m/s only' in outputs[-1].reason
        else:
            assert np.abs(assists[200:]).max() > 0.05 and controller.counters['speed_fades'] == 0


def test_a_profile_of_every_speed_runs_at_the_measured_speed():
    # the named driver is its own model: at a changing speed its torque is the driver's
    t = np.arange(3000) * 0.01
    speed = 20.0 + 6.0 * np.sin(2 * np.pi * t / 30.0)
    run = closed_loop_run('relaxed', 'curvy-road', 30.0, speed=speed)
    profile = profile_from_text('relaxed')
    assert profile.speed_independent
    settings = ControllerSettings(mode='automated', max_torque=100.0, max_torque_rate=1e6,
                                  fade_s=0.0)
    at_speed = HumanLikeController(settings, profile).run(
        run.t, run.curvature, run.lateral_error, run.wheel_angle, run.speed)
    at_25 = HumanLikeController(settings, profile).run(
        run.t, run.curvature, run.lateral_error, run.wheel_angle)
    torque = np.array([o.driver_torque for o in at_speed])
    wrong = np.array([o.driver_torque for o in at_25])
    # the driver's own torque (the run's, without remnant): the measured-speed model
    # follows it; the 25 m/s model does not
    error = np.std(torque[300:] - run.torque[300:]) / np.std(run.torque[300:])
    error_25 = np.std(wrong[300:] - run.torque[300:]) / np.std(run.torque[300:])
    assert error < 0.01 < error_25


def test_speed_information_comes_with_the_profile():
    document = {'model': 'full', 'parameters': dict(get_driver('relaxed').values),
                'reference_speed': 18.5,
                'determined': {'K_p': False, 'K_c': False, 'K_r': False, 'K_t': True}}
    profile = profile_from_document(document)
    assert profile.reference_speed == 18.5 and not profile.speed_independent
    document['determined'] = {'K_p': True, 'K_c': True, 'K_r': True, 'K_t': True}
    assert profile_from_document(document).speed_independent


def test_a_bad_speed_is_bad_input():
    controller = HumanLikeController(ControllerSettings(), profile_from_text('relaxed'))
    out = controller.step(0.0, 0.0, 0.0, 0.0, speed=-3.0)
    assert out.assist_torque == 0.0 and controller.counters['nonfinite'] == 1
    out = controller.step(0.01, 0.0, 0.0, 0.0, speed=float('nan'))
    assert controller.counters['nonfinite'] == 2
