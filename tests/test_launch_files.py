"""The launch files start what exists, with what their nodes declare; vehicle.launch.py works.

``launch`` and ``launch_ros`` are not installable here, so the files are run
against stand-ins that record what they are asked to launch.  The records are
then evaluated the way ``ros2 launch`` does -- launch arguments and their
defaults, ``PathJoinSubstitution``, ``FindPackageShare`` (the ament index),
``PythonExpression``, conditions -- and turned into the command line that
``launch_ros`` gives a node (``-r __node:=NAME``, one ``--params-file`` per
parameter entry: the file named, or a dict written to a YAML file as
``launch_ros`` does, ``-r FROM:=TO`` per remapping).  Each node is then
created in-process (private context) with exactly those arguments.

The parameter files in ``steer_bringup/config`` are checked too: every key is
a parameter the node declares, with a value the node accepts and keeps;
``defaults.yaml`` lists every declared parameter with its default.
"""

import importlib.util
import os
import pathlib
import sys
import time
import types

from steer_common import domains
import numpy as np
import pytest
import rclpy
import yaml
from ament_index_python.packages import get_package_share_directory
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

#: Timing-sensitive (nodes in subprocesses fed in real time): ``make test`` runs the tests marked
#: ``serial`` alone, after the others (pytest.ini).
pytestmark = pytest.mark.serial

ROOT = pathlib.Path(__file__).resolve().parents[1]
LAUNCH_FILES = sorted(ROOT.glob('src/*/launch/*.launch.py'))
CONFIG = ROOT / 'src' / 'steer_bringup' / 'config'
VEHICLE = ROOT / 'src' / 'steer_bringup' / 'launch' / 'vehicle.launch.py'
#: what a user of vehicle.launch.py connects (README)
MY_CAR = {'curvature_topic': '/my_car/road_curvature',
          'lateral_error_topic': '/my_car/lateral_error',
          'torque_topic': '/my_car/steering_torque',
          'wheel_angle_topic': '/my_car/steering_angle',
          'speed_topic': '/my_car/speed',
          'yaw_rate_topic': '/my_car/yaw_rate',
          'heading_error_topic': '/my_car/heading_error',
          'lateral_acceleration_topic': '/my_car/lateral_acceleration',
          'profile_topic': '/my_car/driver_profile',
          'profile_window_topic': '/my_car/driver_profile_window',
          'status_topic': '/my_car/estimator_status',
          'assist_topic': '/my_car/assist_torque'}
#: topics every rclpy node has, whatever the launch file says
NODE_INFRASTRUCTURE = {'/parameter_events', '/rosout', '/diagnostics', '/clock'}


class _Recorded:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def _stand_ins():
    modules = {}
    for name, attributes in {
            'launch': ['LaunchDescription'],
            'launch.actions': ['DeclareLaunchArgument'],
            'launch.conditions': ['IfCondition', 'UnlessCondition'],
            'launch.substitutions': ['LaunchConfiguration', 'PathJoinSubstitution',
                                     'PythonExpression'],
            'launch_ros': [], 'launch_ros.actions': ['Node'],
            'launch_ros.substitutions': ['FindPackageShare']}.items():
        module = types.ModuleType(name)
        for attribute in attributes:
            setattr(module, attribute, type(attribute, (_Recorded,), {}))
        modules[name] = module
    return modules


class Launched:
    """A launch file's description, evaluated for given launch arguments."""

    def __init__(self, path, monkeypatch, **launch_arguments):
        for name, module in _stand_ins().items():
            monkeypatch.setitem(sys.modules, name, module)
        spec = importlib.util.spec_from_file_location(path.stem.replace('.', '_'), path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        entities = module.generate_launch_description().args[0]
        self.path = path
        self.declared = {e.args[0]: e for e in entities
                         if type(e).__name__ == 'DeclareLaunchArgument'}
        self.nodes = [e for e in entities if type(e).__name__ == 'Node']
        unknown = set(launch_arguments) - set(self.declared)
        assert not unknown, f'{path.name} declares no argument {unknown}'
        self.given = {k: str(v) for k, v in launch_arguments.items()}

    def resolve(self, value):
        """Evaluate a substitution (or a list of them: concatenated) as ``ros2 launch`` does."""
        kind = type(value).__name__
        if isinstance(value, (str, bool, int, float)):
            return value
        if isinstance(value, (list, tuple)):
            return ''.join(str(self.resolve(v)) for v in value)
        if kind == 'LaunchConfiguration':
            name = value.args[0]
            assert name in self.declared, f'{self.path.name}: undeclared argument {name!r}'
            if name in self.given:
                return self.given[name]
            return str(self.resolve(self.declared[name].kwargs['default_value']))
        if kind == 'PathJoinSubstitution':
            return os.path.join(*[str(self.resolve(part)) for part in value.args[0]])
        if kind == 'FindPackageShare':
            return get_package_share_directory(self.resolve(value.args[0]))
        if kind == 'PythonExpression':
            return str(eval(self.resolve(value.args[0])))
        raise AssertionError(f'{self.path.name}: no evaluation for {kind} in this test')

    def condition(self, node):
        """Whether the node's condition (if any) holds."""
        condition = node.kwargs.get('condition')
        if condition is None:
            return True
        text = str(self.resolve(condition.args[0])).strip().lower()
        assert text in ('true', 'false', '1', '0'), f'not a boolean for a condition: {text!r}'
        holds = text in ('true', '1')
        return holds if type(condition).__name__ == 'IfCondition' else not holds

    def ros_arguments(self, node, directory):
        """The node's arguments after ``--ros-args``, as launch_ros gives them."""
        name = node.kwargs.get('name')
        arguments = ['-r', f'__node:={self.resolve(name)}'] if name else []
        for index, entry in enumerate(node.kwargs.get('parameters', [])):
            if isinstance(entry, dict):
                # launch_ros writes a dict to a file; values are evaluated and YAML-typed
                values = {key: yaml.safe_load(str(self.resolve(value)))
                          if not isinstance(value, (bool, int, float)) else value
                          for key, value in entry.items()}
                path = pathlib.Path(directory) / f'{name}_{index}.yaml'
                path.write_text(yaml.safe_dump({'/**': {'ros__parameters': values}}))
            else:
                path = self.resolve(entry)
            arguments += ['--params-file', str(path)]
        for source, target in node.kwargs.get('remappings', []):
            arguments += ['-r', f'{self.resolve(source)}:={self.resolve(target)}']
        return arguments


def _node_classes():
    from steer_controller.controller_node import ControllerNode
    from steer_estimator.estimator_node import EstimatorNode
    from steer_sim.replay_node import ReplayNode
    from steer_sim.simulator_node import SimulatorNode
    return {('steer_sim', 'simulator'): SimulatorNode, ('steer_sim', 'replay'): ReplayNode,
            ('steer_estimator', 'estimator'): EstimatorNode,
            ('steer_controller', 'controller'): ControllerNode}


def _entry_points(package):
    text = (ROOT / 'src' / package / 'setup.py').read_text()
    return {line.split('=')[0].strip().strip('\'"') for line in text.splitlines()
            if '_node:main' in line or ':main' in line}


def _file_parameters(path, node_name):
    """The ``ros__parameters`` of ``node_name`` in a parameter file (its own and ``/**``)."""
    document = yaml.safe_load(pathlib.Path(path).read_text()) or {}
    found = {}
    for key in ('/**', node_name, '/' + node_name):
        found.update((document.get(key) or {}).get('ros__parameters', {}))
    return found


@pytest.fixture
def context():
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    with domains.domain_id() as domain_id:
        ctx = Context()
        rclpy.init(context=ctx, domain_id=domain_id)
        try:
            yield ctx
        finally:
            ctx.try_shutdown()


def _check_node(launched, node, ctx, directory):
    """Create the node as launched; check its parameters; return it (to be destroyed)."""
    package, executable = node.kwargs['package'], node.kwargs['executable']
    assert executable in _entry_points(package), (package, executable)
    name = node.kwargs.get('name', executable)
    arguments = launched.ros_arguments(node, directory)
    instance = _node_classes()[package, executable](context=ctx,
                                                    cli_args=['--ros-args'] + arguments)
    declared = set(instance._parameters)
    files = [arguments[i + 1] for i, a in enumerate(arguments) if a == '--params-file']
    for path in files:
        values = _file_parameters(path, name)
        unknown = set(values) - declared
        assert not unknown, (launched.path.name, executable, path, unknown)
        for key, value in values.items():
            assert instance.get_parameter(key).value == value, (path, key)
    return instance


#: launch arguments that switch nodes on or off, and a value that switches
SWITCHES = {'realtime_factor': '0.0', 'controller': 'true'}


@pytest.mark.parametrize('path', LAUNCH_FILES, ids=lambda p: p.name)
def test_launch_file_nodes_and_parameters_exist(path, monkeypatch, context, tmp_path):
    launched = Launched(path, monkeypatch)
    assert launched.nodes, 'the launch file starts no node'
    variants = [{}] + [{name: value} for name, value in SWITCHES.items()
                       if name in launched.declared]
    started = set()
    for arguments in variants:
        launched = Launched(path, monkeypatch, **arguments)
        for index, node in enumerate(launched.nodes):
            if launched.condition(node):
                started.add(index)
                _check_node(launched, node, context, tmp_path).destroy_node()
    assert started == set(range(len(launched.nodes))), \
        f'{path.name}: nodes {set(range(len(launched.nodes))) - started} never start'


def test_every_launch_file_is_installed():
    for path in LAUNCH_FILES:
        package = path.parents[1].name
        setup = (ROOT / 'src' / package / 'setup.py').read_text()
        assert f'launch/{path.name}' in setup or "glob('launch/" in setup, path
        share = pathlib.Path(get_package_share_directory(package))
        assert (share / 'launch' / path.name).read_text() == path.read_text(), \
            f'{path.name} is not installed as it is (make build)'
    for path in CONFIG.glob('*.yaml'):
        share = pathlib.Path(get_package_share_directory('steer_bringup'))
        assert (share / 'config' / path.name).read_text() == path.read_text(), path


@pytest.mark.parametrize('path', sorted(CONFIG.glob('*.yaml')), ids=lambda p: p.name)
def test_parameter_files_name_declared_parameters_with_accepted_values(path, context):
    document = yaml.safe_load(path.read_text())
    classes = {'estimator': _node_classes()['steer_estimator', 'estimator'],
               'controller': _node_classes()['steer_controller', 'controller']}
    assert set(document) <= set(classes), f'{path.name}: sections {set(document)}'
    for name, cls in classes.items():
        values = document.get(name, {}).get('ros__parameters', {})
        instance = cls(context=context, cli_args=['--ros-args', '--params-file', str(path)])
        try:
            assert set(values) <= set(instance._parameters), (path.name, name)
            for key, value in values.items():
                assert instance.get_parameter(key).value == value, (path.name, name, key)
            if path.name == 'defaults.yaml':
                bare = Node('bare', context=context)     # what rclpy declares in every node
                declared = set(instance._parameters) - set(bare._parameters)
                bare.destroy_node()
                assert set(values) == declared, (name, declared ^ set(values))
                default = cls(context=context)
                try:
                    for key, value in values.items():
                        assert default.get_parameter(key).value == value, (name, key)
                finally:
                    default.destroy_node()
        finally:
            instance.destroy_node()


def test_vehicle_launch_remaps_every_signal_and_starts_the_controller_on_request(
        monkeypatch, context, tmp_path):
    by_default = Launched(VEHICLE, monkeypatch)
    assert [n.kwargs['executable'] for n in by_default.nodes if by_default.condition(n)] \
        == ['estimator']
    assert by_default.resolve(by_default.declared['params_file'].kwargs['default_value']) == \
        str(pathlib.Path(get_package_share_directory('steer_bringup')) / 'config'
            / 'vehicle.yaml')
    launched = Launched(VEHICLE, monkeypatch, controller='true', **MY_CAR)
    started = [n for n in launched.nodes if launched.condition(n)]
    assert [n.kwargs['executable'] for n in started] == ['estimator', 'controller']
    assert not any('simulator' in n.kwargs['executable'] for n in launched.nodes)
    for node in started:
        instance = _check_node(launched, node, context, tmp_path)
        try:
            topics = {s.topic_name for s in instance.subscriptions} | \
                     {p.topic_name for p in instance.publishers}
            ours = topics - NODE_INFRASTRUCTURE
            # every topic the node reads or writes is the car's (nothing left on a default)
            assert ours and all(t.startswith('/my_car/') for t in ours), (node.kwargs, topics)
            assert instance.get_parameter('use_sim_time').value is False
        finally:
            instance.destroy_node()
    estimator_topics = set(MY_CAR.values()) - {MY_CAR['assist_topic']}
    controller_topics = set(MY_CAR.values()) - {
        MY_CAR['torque_topic'], MY_CAR['status_topic'], MY_CAR['profile_window_topic']}
    assert {a.split(':=')[1] for a in launched.ros_arguments(started[0], tmp_path)
            if ':=/my_car/' in a} == estimator_topics
    assert {a.split(':=')[1] for a in launched.ros_arguments(started[1], tmp_path)
            if ':=/my_car/' in a} == controller_topics


def test_vehicle_launch_with_a_params_file_and_remapped_topics_publishes_a_profile(
        monkeypatch, context, tmp_path):
    from steer_common.qos import PROFILE_QOS, SIGNAL_QOS
    from steer_msgs.msg import DriverProfile, ScalarStamped
    from steer_sim.simulation import ClosedLoopSimulation, SimulationConfig
    params = tmp_path / 'my_car.yaml'
    # a short window and a small GA: a fit of about a second; the drive is noise-free, so the
    # observer's error draws (a real car's sensor noise) are left out, as in the node's tests
    params.write_text(yaml.safe_dump({'estimator': {'ros__parameters': {
        'window_s': 10.0, 'hop_s': 10.0, 'population': 30, 'generations': 5, 'seed': 3,
        'fit_isolation': 'thread', 'use_ground_truth': False,
        'engine_options': 'observer_draws=0'}}}))
    launched = Launched(VEHICLE, monkeypatch, params_file=str(params), **MY_CAR)
    (node,) = [n for n in launched.nodes if launched.condition(n)]
    estimator = _check_node(launched, node, context, tmp_path)
    feeder = Node('my_car', context=context)
    executor = SingleThreadedExecutor(context=context)
    try:
        assert estimator.get_parameter('window_s').value == 10.0
        assert estimator.get_parameter('fit_isolation').value == 'thread'
        # the four signals, the speed and a yaw-rate sensor, all on the car's own topics
        signals = ('curvature', 'lateral_error', 'torque', 'wheel_angle', 'speed', 'yaw_rate')
        pubs = {s: feeder.create_publisher(ScalarStamped, MY_CAR[f'{s}_topic'], SIGNAL_QOS)
                for s in signals}
        profiles, default_profiles = [], []
        feeder.create_subscription(DriverProfile, MY_CAR['profile_topic'], profiles.append,
                                   PROFILE_QOS)
        feeder.create_subscription(DriverProfile, '/driver_profile', default_profiles.append,
                                   PROFILE_QOS)
        executor.add_node(estimator)
        executor.add_node(feeder)

        def spin_until(condition, timeout):
            end = time.monotonic() + timeout
            while not condition() and time.monotonic() < end:
                executor.spin_once(timeout_sec=0.01)
            return condition()

        assert spin_until(lambda: all(p.get_subscription_count() for p in pubs.values()), 5.0)
        assert feeder.count_subscribers('/steering/torque') == 0
        sim = ClosedLoopSimulation(SimulationConfig(driver='tight', scenario='mixed-road',
                                                    seed=4, remnant_std=0.002, duration=10.5))
        rows = [sim.step() for _ in range(sim.total_samples)]
        for start in range(0, len(rows), 50):       # in chunks, each waited for (no loss)
            chunk = rows[start:start + 50]
            for row in chunk:
                for signal in signals:
                    msg = ScalarStamped()
                    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(
                        row.index * 10_000_000, 10 ** 9)
                    msg.value = float(getattr(row, signal))
                    pubs[signal].publish(msg)
            sent = len(signals) * (start + len(chunk))
            assert spin_until(lambda: sum(estimator.counters()['received'].values()) >= sent,
                              10.0), 'samples lost on the remapped topics'
        assert spin_until(lambda: profiles, 60.0), estimator.counters()
        assert all(estimator.counters()['accepted'][s] == len(rows) for s in signals)
        (profile,) = profiles
        assert profile.source == DriverProfile.SOURCE_ESTIMATE
        assert (profile.window_end.sec, profile.window_end.nanosec) >= (9, 0)
        assert np.isfinite(profile.values).all() and not default_profiles
    finally:
        executor.shutdown()
        estimator.destroy_node()
        feeder.destroy_node()
