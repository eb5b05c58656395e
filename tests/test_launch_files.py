"""The launch files start executables that exist, with parameters their nodes declare.

``launch`` and ``launch_ros`` are not installable here, so the files are run
against stand-ins that record what they are asked to launch; each node is
then created in-process (private context) to read its declared parameters.
"""

import importlib.util
import os
import pathlib
import sys
import types

import domain_coordinator
import pytest
import rclpy
from rclpy.context import Context

ROOT = pathlib.Path(__file__).resolve().parents[1]
LAUNCH_FILES = sorted(ROOT.glob('src/*/launch/*.launch.py'))


class _Recorded:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def _stand_ins():
    modules = {}
    for name, attributes in {
            'launch': ['LaunchDescription'],
            'launch.actions': ['DeclareLaunchArgument'],
            'launch.conditions': ['IfCondition', 'UnlessCondition'],
            'launch.substitutions': ['LaunchConfiguration', 'PythonExpression'],
            'launch_ros': [], 'launch_ros.actions': ['Node']}.items():
        module = types.ModuleType(name)
        for attribute in attributes:
            setattr(module, attribute, type(attribute, (_Recorded,), {}))
        modules[name] = module
    return modules


def _launched(path, monkeypatch):
    for name, module in _stand_ins().items():
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location(path.stem.replace('.', '_'), path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    entities = description.args[0]
    arguments = {e.args[0] for e in entities if type(e).__name__ == 'DeclareLaunchArgument'}
    nodes = [e for e in entities if type(e).__name__ == 'Node']
    return arguments, nodes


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


@pytest.mark.parametrize('path', LAUNCH_FILES, ids=lambda p: p.name)
def test_launch_file_nodes_and_parameters_exist(path, monkeypatch):
    arguments, nodes = _launched(path, monkeypatch)
    assert nodes, 'the launch file starts no node'
    classes = _node_classes()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    with domain_coordinator.domain_id() as domain_id:
        ctx = Context()
        rclpy.init(context=ctx, domain_id=domain_id)
        try:
            for node in nodes:
                package, executable = node.kwargs['package'], node.kwargs['executable']
                assert executable in _entry_points(package), (package, executable)
                instance = classes[package, executable](context=ctx)
                try:
                    declared = set(instance._parameters)
                finally:
                    instance.destroy_node()
                for parameters in node.kwargs.get('parameters', []):
                    unknown = set(parameters) - declared
                    assert not unknown, (path.name, executable, unknown)
                    for value in parameters.values():
                        if type(value).__name__ == 'LaunchConfiguration':
                            assert value.args[0] in arguments, (path.name, value.args[0])
        finally:
            ctx.try_shutdown()


def test_every_launch_file_is_installed():
    for path in LAUNCH_FILES:
        package = path.parents[1].name
        setup = (ROOT / 'src' / package / 'setup.py').read_text()
        assert f'launch/{path.name}' in setup or "glob('launch/" in setup, path
