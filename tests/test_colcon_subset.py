"""The estimator on its own: built with colcon up to steer_estimator, run from that prefix only.

What a ROS user who wants only the onboard estimator does: ``colcon build
--packages-up-to steer_estimator`` (here into a fresh build and install base,
with the environment the Makefile gives colcon: the venv is the underlay), then
``source install/setup.bash`` and ``ros2 run steer_estimator estimator``.  The
test checks that colcon selects exactly steer_msgs, steer_model, steer_common
and steer_estimator, runs the installed ``estimator`` script with the
environment ``setup.bash`` gives (taken from a clean shell), feeds it samples
from this process and receives a profile.

Only that prefix may serve the node: the interpreter runs with ``-S`` (no
``site``: the venv's ``.pth`` files, which put every package's editable source
tree on the import path, are not read), with the prefix's ``PYTHONPATH`` and,
after it, the venv's site-packages for rclpy and the third-party modules; the
ROS wheels' libraries go on ``LD_LIBRARY_PATH`` as their start-up hook would put
them.  A wrapper records ``sys.modules`` when the node's process exits; a
``sitecustomize`` beside it does the same in the fit process (which the node
starts with the same path, ``site`` enabled).  Neither may have imported the
simulator, the controller, dask, distributed or pyarrow, and every steer module
must come from the fresh prefix.
"""

import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import sysconfig
import time

import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from steer_common import domains

#: Timing-sensitive (a node in a subprocess fed best-effort samples in real time): ``make
#: test`` runs the tests marked ``serial`` alone, after the others (pytest.ini).
pytestmark = pytest.mark.serial

ROOT = pathlib.Path(__file__).resolve().parents[1]
VENV = pathlib.Path(sys.prefix)
SUBSET = {'steer_msgs', 'steer_model', 'steer_common', 'steer_estimator'}
FORBIDDEN = ('steer_sim', 'steer_controller', 'steer_bringup', 'steer_fleet',
             'steer_experiments', 'dask', 'distributed', 'pyarrow')

WRAPPER = '''\
import atexit, json, os, runpy, sys


def _record():
    modules = {name: getattr(module, '__file__', None)
               for name, module in list(sys.modules.items())}
    path = os.path.join(os.environ['STEER_MODULES_DIR'], 'node-%d.json' % os.getpid())
    with open(path, 'w') as f:
        json.dump({'modules': modules, 'path': sys.path, 'no_site': sys.flags.no_site}, f)


atexit.register(_record)
script = sys.argv[1]
sys.argv = sys.argv[1:]
runpy.run_path(script, run_name='__main__')
'''
SITECUSTOMIZE = '''\
import atexit, json, os, sys

if 'steer_estimator.fit_process' in ' '.join(sys.orig_argv):
    def _record():
        modules = {name: getattr(module, '__file__', None)
                   for name, module in list(sys.modules.items())}
        path = os.path.join(os.environ['STEER_MODULES_DIR'], 'fit-%d.json' % os.getpid())
        with open(path, 'w') as f:
            json.dump({'modules': modules, 'path': sys.path}, f)

    atexit.register(_record)
'''


def _copy_numba_cache(install):
    """Give the fresh steer_model the numba cache of the source tree's (if it has one).

    Numba checks each cached kernel against its source file's stamp (mtime and size, which
    the install keeps) and compiles anew on a mismatch: without it the first fit in the
    fresh prefix spends about 15 s compiling, which is no part of what is tested here.
    """
    source = ROOT / 'src' / 'steer_model' / 'steer_model' / '__pycache__'
    target = next(install.glob('steer_model/lib/python3*/site-packages/steer_model'))
    (target / '__pycache__').mkdir(exist_ok=True)
    for path in list(source.glob('*.nbi')) + list(source.glob('*.nbc')):
        shutil.copy2(path, target / '__pycache__' / path.name)


def _setup_environment(install):
    """The environment ``source install/setup.bash`` gives, from a clean one on the venv."""
    clean = {'HOME': os.environ.get('HOME', '/root'), 'PATH': f'{VENV / "bin"}:/usr/bin:/bin',
             'AMENT_PREFIX_PATH': str(VENV)}
    text = subprocess.run(['bash', '-c', f'source {install}/setup.bash >/dev/null && env -0'],
                          env=clean, capture_output=True, text=True, check=True).stdout
    return dict(item.split('=', 1) for item in text.split('\0') if '=' in item)


def test_colcon_up_to_the_estimator_builds_only_its_four_packages(colcon_subset):
    # the build itself: tests/conftest.py (started when collection ends)
    _, built, seconds = colcon_subset
    print(f'colcon build --packages-up-to steer_estimator: {seconds:.1f} s')
    assert built == SUBSET


def test_the_estimator_runs_from_that_prefix_only_and_publishes_a_profile(colcon_subset,
                                                                          tmp_path):
    from steer_common.qos import PROFILE_QOS, SIGNAL_QOS
    from steer_model.datasets import closed_loop_run
    from steer_msgs.msg import DriverProfile, EstimatorStatus, ScalarStamped
    base, _, _ = colcon_subset
    install = base / 'install'
    _copy_numba_cache(install)
    env = _setup_environment(install)
    site = sysconfig.get_paths()['purelib']
    env['PYTHONPATH'] = os.pathsep.join([str(tmp_path), env['PYTHONPATH'], site])
    libs = [str(VENV / 'lib')] + sorted(str(p) for p in pathlib.Path(site).glob('ros_*.libs')
                                        if not p.name.startswith('ros_ws_'))
    env['LD_LIBRARY_PATH'] = os.pathsep.join(
        [p for p in env.get('LD_LIBRARY_PATH', '').split(os.pathsep) if p] + libs)
    env['_ROS_WHEELS_BOOTSTRAP_COMPLETE'] = '1'      # the libraries are on the path already
    env['STEER_MODULES_DIR'] = str(tmp_path)
    env['ROS_LOG_DIR'] = str(tmp_path / 'ros')
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    (tmp_path / 'run_recorded.py').write_text(WRAPPER)
    (tmp_path / 'sitecustomize.py').write_text(SITECUSTOMIZE)
    script = install / 'steer_estimator' / 'lib' / 'steer_estimator' / 'estimator'
    with domains.domain_id() as domain:
        env['ROS_DOMAIN_ID'] = str(domain)
        log = open(tmp_path / 'estimator.log', 'w+')
        node = subprocess.Popen(
            [sys.executable, '-S', str(tmp_path / 'run_recorded.py'), str(script),
             '--ros-args', '-p', 'window_s:=10.0', '-p', 'hop_s:=10.0', '-p', 'seed:=3',
             '-p', 'population:=30', '-p', 'generations:=5', '-p', 'use_ground_truth:=false',
             # the drive is noise-free, its wind at the centre of gravity (closed_loop_run):
             # no yaw moment and no sensor noise for the observer's error to allow for
             '-p', 'yaw_moment_std:=0.0', '-p', 'engine_options:=observer_draws=0'],
            cwd=tmp_path, env=env, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
            start_new_session=True)
        ctx = Context()
        rclpy.init(context=ctx, domain_id=domain)
        feeder = Node('car', context=ctx)
        executor = SingleThreadedExecutor(context=ctx)
        try:
            signals = ('curvature', 'lateral_error', 'torque', 'wheel_angle')
            topics = {'curvature': 'road/curvature', 'lateral_error': 'vehicle/lateral_error',
                      'torque': 'steering/torque', 'wheel_angle': 'steering/wheel_angle'}
            pubs = {s: feeder.create_publisher(ScalarStamped, topics[s], SIGNAL_QOS)
                    for s in signals}
            profiles = []
            feeder.create_subscription(DriverProfile, 'driver_profile', profiles.append,
                                       PROFILE_QOS)
            statuses = []           # what the node says it does: in the message of a failure
            feeder.create_subscription(EstimatorStatus, 'estimator/status', statuses.append,
                                       PROFILE_QOS)
            executor.add_node(feeder)

            def spin_until(condition, timeout):
                end = time.monotonic() + timeout
                while not condition() and time.monotonic() < end and node.poll() is None:
                    executor.spin_once(timeout_sec=0.01)
                return condition()

            def output():
                log.flush()
                said = [f'{m.state}: {m.message} ({m.buffered_samples} samples buffered, '
                        f'{m.fits_done} fits, {m.fits_rejected} rejected)' for m in statuses[-3:]]
                return ((tmp_path / 'estimator.log').read_text()[-4000:]
                        + '\nestimator/status: ' + (' | '.join(said) or 'nothing'))

            assert spin_until(lambda: all(p.get_subscription_count() for p in pubs.values()),
                              60.0), output()
            # a publisher matches its subscriber before the subscriber has matched it: what
            # is sent at once may still be dropped (best effort); and the first window is the
            # 10 s from the first sample the node got: 3 s of slack
            spin_until(lambda: False, 0.5)
            table = closed_loop_run('tight', 'mixed-road', 13.0, 0.01, 4, 0.002)
            columns = dict(zip(signals, (table.curvature, table.lateral_error, table.torque,
                                         table.wheel_angle)))
            for n in range(len(table)):
                for signal_name in signals:
                    msg = ScalarStamped()
                    stamp = divmod(n * 10_000_000, 10 ** 9)
                    msg.header.stamp.sec, msg.header.stamp.nanosec = stamp
                    msg.value = float(columns[signal_name][n])
                    pubs[signal_name].publish(msg)
                if n % 10 == 9:
                    spin_until(lambda: False, 0.02)      # let the transport keep up (5x real time)
            assert spin_until(lambda: profiles, 90.0), output()
            assert profiles[0].source == DriverProfile.SOURCE_ESTIMATE
            node.send_signal(signal.SIGINT)
            assert node.wait(30) == 0, output()
        finally:
            if node.poll() is None:
                node.kill()
                node.wait()
            executor.shutdown()
            feeder.destroy_node()
            ctx.try_shutdown()
            log.close()
    records = {p.name: json.loads(p.read_text()) for p in tmp_path.glob('*-*.json')}
    assert any(n.startswith('node-') for n in records), 'the node recorded no modules'
    assert any(n.startswith('fit-') for n in records), 'the fit process recorded no modules'
    for name, record in records.items():
        modules = record['modules']
        imported = sorted(m for m in modules if m.split('.')[0] in FORBIDDEN)
        assert not imported, f'{name}: imported {imported}'
        for module, file in modules.items():
            if module.split('.')[0] in SUBSET - {'steer_msgs'} or module == 'steer_msgs.msg':
                assert file and file.startswith(str(install)), (name, module, file)
    node_record = next(r for n, r in records.items() if n.startswith('node-'))
    assert node_record['no_site'] and 'steer_estimator.estimator_node' in node_record['modules']
