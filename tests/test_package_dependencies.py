"""Each package's package.xml names what its code imports, and only what it needs.

``rosdep install`` and ``ros2 run`` on a ROS install see only package.xml: an
import it does not name fails on import there, whatever this venv holds.  For
every ament_python package under ``src/`` the imports of its code (``ast``
over the package's Python files and ``launch/*.py``; ``test/`` and setup.py
left out) are mapped to package.xml keys, and

- every third-party or workspace import is an ``<exec_depend>`` (or
  ``<depend>``), a launch file's ``Node(package=...)`` included;
- every ``<exec_depend>`` is imported, or is in :data:`RUNTIME_ONLY` with the
  reason it is needed without an import;
- what the tests import is an exec or ``<test_depend>``;
- a dependency without a rosdep key (:data:`PIP_ONLY`) is not in package.xml
  but in the package's README with its pin from requirements/constraints.txt.

The rosdep keys of :data:`ROSDEP` were looked up in rosdep's python.yaml
(ros/rosdistro, ``rosdep/python.yaml``); the modules of :data:`PIP_ONLY` have
no key there (``python3-bokeh-pip`` is a pip key of rosdep: declared).
"""

import ast
import pathlib
import re
import sys
import xml.etree.ElementTree as ET

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
SRC = ROOT / 'src'

#: Python module -> rosdep key (checked in rosdep/python.yaml)
ROSDEP = {
    'numpy': 'python3-numpy', 'scipy': 'python3-scipy', 'matplotlib': 'python3-matplotlib',
    'numba': 'python3-numba', 'tqdm': 'python3-tqdm', 'yaml': 'python3-yaml',
    'ruamel': 'python3-ruamel.yaml', 'pytest': 'python3-pytest',
}
#: Python module -> its distribution on PyPI; no rosdep key: named in the README with its pin
PIP_ONLY = {
    'threadpoolctl': 'threadpoolctl', 'rosbags': 'rosbags', 'mcap': 'mcap',
    'mcap_ros2': 'mcap-ros2-support', 'backports': 'backports.zstd', 'lz4': 'lz4',
    'pyarrow': 'pyarrow', 'distributed': 'distributed',
}
#: ROS packages whose Python module has the package's name
ROS = {'rclpy', 'rcl_interfaces', 'builtin_interfaces', 'diagnostic_msgs', 'rosgraph_msgs',
       'std_msgs', 'launch', 'launch_ros', 'ament_index_python', 'domain_coordinator',
       'ament_flake8', 'ament_pep257'}
#: standard-library modules of later Pythons, imported under a version check
LATER_STDLIB = {'compression'}      # Python 3.14's compression.zstd (backports.zstd before)
#: (package, key) -> why it is declared although no code imports it
RUNTIME_ONLY = {
    ('steer_common', 'steer_msgs'): 'steer_common.bags registers the bag message types from '
                                    'its .msg files (share directory, found by the ament index)',
    ('steer_fleet', 'python3-bokeh-pip'): 'the Dask dashboard (distributed) is served with '
                                          'bokeh; steer-fleet prints its address',
}
#: (package, PyPI distribution) -> why the README names it although no code imports it
PIP_RUNTIME_ONLY = {
    ('steer_fleet', 'dask'): 'distributed runs on it; its `dask scheduler` and `dask worker` '
                             'commands start a cluster',
    ('steer_fleet', 'bokeh'): 'the Dask dashboard',
}
#: the packages whose code may import the simulator or the controller
LOOP_PACKAGES = {'steer_bringup'}


def _packages():
    found = {}
    for xml in sorted(SRC.glob('*/package.xml')):
        root = ET.parse(xml).getroot()
        if root.findtext('export/build_type', '').strip() == 'ament_python':
            found[root.findtext('name').strip()] = xml.parent
    return found


PACKAGES = _packages()
WORKSPACE = {xml.parent.name for xml in SRC.glob('*/package.xml')}


def _declared(path, *tags):
    root = ET.parse(path / 'package.xml').getroot()
    return {e.text.strip() for tag in tags for e in root.findall(tag)}


def _python_files(path, tests):
    if tests:
        return sorted((path / 'test').glob('*.py'))
    return sorted((path / path.name).rglob('*.py')) + sorted((path / 'launch').glob('*.py'))


def _imports(files):
    """Map each top-level module imported by ``files`` to the files importing it."""
    found = {}
    for file in files:
        tree = ast.parse(file.read_text(), str(file))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module]
            else:
                continue
            for name in names:
                found.setdefault(name.split('.')[0], set()).add(file.name)
    return found


def _launched_packages(path):
    """Packages that the launch files start nodes of (``Node(package='...')``)."""
    found = set()
    for file in sorted((path / 'launch').glob('*.py')):
        for node in ast.walk(ast.parse(file.read_text())):
            if isinstance(node, ast.Call):
                for keyword in node.keywords:
                    if keyword.arg == 'package' and isinstance(keyword.value, ast.Constant):
                        found.add(keyword.value.value)
    return found


def _key(module, package):
    """The package.xml key of ``module``; None for the standard library and the package."""
    if module in sys.stdlib_module_names or module in LATER_STDLIB or module == package:
        return None
    if module in WORKSPACE or module in ROS:
        return module
    if module in ROSDEP:
        return ROSDEP[module]
    if module in PIP_ONLY:
        return 'pip:' + PIP_ONLY[module]
    raise AssertionError(f'{package} imports {module!r}: add its rosdep key to ROSDEP (or '
                         f'to PIP_ONLY if rosdep has none) in {pathlib.Path(__file__).name}')


def _keys(path, tests=False):
    keys = {}
    for module, files in _imports(_python_files(path, tests)).items():
        key = _key(module, path.name)
        if key is not None:
            keys.setdefault(key, set()).update(files)
    if not tests:
        for package in _launched_packages(path) - {path.name}:
            keys.setdefault(package, set()).add('launch/')
    return keys


def _pins():
    pins = {}
    for line in (ROOT / 'requirements' / 'constraints.txt').read_text().splitlines():
        match = re.match(r'^([A-Za-z0-9_.\-]+)==(\S+)', line.strip())
        if match:
            pins[match.group(1).lower()] = match.group(2)
    return pins


@pytest.mark.parametrize('package', sorted(PACKAGES))
def test_every_import_of_the_code_is_declared(package):
    path = PACKAGES[package]
    declared = _declared(path, 'exec_depend', 'depend')
    missing = {key: sorted(files) for key, files in _keys(path).items()
               if not key.startswith('pip:') and key not in declared}
    assert not missing, f'{package}/package.xml lacks <exec_depend> for {missing}'


@pytest.mark.parametrize('package', sorted(PACKAGES))
def test_every_declared_dependency_is_used(package):
    path = PACKAGES[package]
    used = set(_keys(path))
    unused = {key for key in _declared(path, 'exec_depend', 'depend') - used
              if (package, key) not in RUNTIME_ONLY}
    assert not unused, f'{package}/package.xml declares {sorted(unused)}, which its code ' \
                       f'does not import (if needed at run time, say why in RUNTIME_ONLY)'
    stale = {key for (name, key) in RUNTIME_ONLY
             if name == package and key not in _declared(path, 'exec_depend', 'depend')}
    assert not stale, f'RUNTIME_ONLY names {stale}, not declared by {package}'


@pytest.mark.parametrize('package', sorted(PACKAGES))
def test_what_the_tests_import_is_declared(package):
    path = PACKAGES[package]
    declared = _declared(path, 'exec_depend', 'depend', 'test_depend')
    missing = {key: sorted(files) for key, files in _keys(path, tests=True).items()
               if not key.startswith('pip:') and key not in declared}
    assert not missing, f'{package}/package.xml lacks <test_depend> for {missing}'


@pytest.mark.parametrize('package', sorted(PACKAGES))
def test_pip_only_dependencies_are_in_the_readme_with_their_pin(package):
    path = PACKAGES[package]
    readme = path / 'README.md'
    assert readme.is_file(), f'{package} has no README.md'
    text = readme.read_text()
    pins = _pins()
    wanted = {key[4:] for key in list(_keys(path)) + list(_keys(path, tests=True))
              if key.startswith('pip:')}
    wanted |= {dist for (name, dist) in PIP_RUNTIME_ONLY if name == package}
    for dist in sorted(wanted):
        pin = pins.get(dist.lower())
        assert pin, f'{dist} is not pinned in requirements/constraints.txt'
        assert f'{dist}=={pin}' in text, f'{package}/README.md does not name {dist}=={pin}'
    for key in _declared(path, 'exec_depend', 'depend', 'test_depend'):
        assert not key.startswith('pip:')


@pytest.mark.parametrize('package', sorted(PACKAGES))
def test_each_package_has_its_linter_tests(package):
    path = PACKAGES[package]
    for name in ('test_flake8.py', 'test_pep257.py'):
        assert (path / 'test' / name).is_file(), f'{package}/test/{name}'


def test_only_the_bringup_package_uses_the_simulator_or_the_controller():
    for package, path in PACKAGES.items():
        if package in LOOP_PACKAGES:
            continue
        for other in ('steer_sim', 'steer_controller'):
            if other == package:
                continue
            assert other not in _keys(path), f'{package} imports {other}'
            assert other not in _declared(path, 'exec_depend', 'depend'), \
                f'{package}/package.xml depends on {other}'
    # and the estimator's run-time closure holds neither
    closure, todo = set(), ['steer_estimator']
    while todo:
        package = todo.pop()
        if package in closure or package not in WORKSPACE:
            continue
        closure.add(package)
        todo += sorted(_declared(SRC / package, 'exec_depend', 'depend',
                                 'build_depend', 'buildtool_depend'))
    assert closure == {'steer_estimator', 'steer_common', 'steer_model', 'steer_msgs'}, closure
