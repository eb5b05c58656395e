#!/usr/bin/env python3
"""
Make the colcon-built (ament_cmake) packages usable from the venv.

Nothing has to be sourced afterwards: ``.venv/bin/python`` and every console
script in ``.venv/bin`` can ``from steer_msgs.msg import DriverProfile`` and
publish/subscribe it. Two hooks are written into the venv's site-packages:

``steer_workspace.pth``
    one line per ``install/<pkg>/lib/pythonX.Y/site-packages`` of a non-Python
    (ament_cmake) package, so its generated Python code is on ``sys.path``;
    plus one ``import`` line that sets ``AMENT_PREFIX_PATH`` (only when it is
    unset) to the workspace's install prefixes and the venv, so that
    ``ament_index_python`` finds the workspace's packages too.

``ros_ws_<pkg>.libs`` -> ``install/<pkg>/lib`` (symlinks)
    The typesupport libraries (``libsteer_msgs__rosidl_typesupport_*.so``) are
    found by the dynamic loader through ``LD_LIBRARY_PATH`` only (rmw loads
    them with ``dlopen`` by bare name). The ROS wheels already solve this for
    their own libraries: ``ros_wheels_bootstrapper.pth`` re-executes the
    interpreter once at start-up with ``LD_LIBRARY_PATH`` set to
    ``<venv>/lib`` plus every ``site-packages/ros_*.libs`` directory. A
    symlink with a matching name puts our ``lib`` directory on that path.

The ament_python packages are *not* handled here: they are pip-installed in
editable mode (tools/install_editable.py), so their own entry is in the venv.

Idempotent; files are only rewritten when their content changes. Stale
``ros_ws_*.libs`` links (package removed) are deleted.

Usage::

    .venv/bin/python tools/link_workspace.py [--install-base install]
"""

import argparse
import os
import sys
import sysconfig
import xml.etree.ElementTree as ET
from pathlib import Path

PTH_NAME = 'steer_workspace.pth'
LINK_PREFIX = 'ros_ws_'
LINK_SUFFIX = '.libs'


def build_type(package_xml):
    """Return the <export><build_type> of a package.xml ('' when absent)."""
    try:
        root = ET.parse(package_xml).getroot()
    except (ET.ParseError, OSError):
        return ''
    node = root.find('export/build_type')
    return (node.text or '').strip() if node is not None else ''


def installed_packages(install_base):
    """Yield (name, prefix, build_type) of the packages in an isolated install base."""
    if not install_base.is_dir():
        return
    for prefix in sorted(install_base.iterdir()):
        if not prefix.is_dir():
            continue
        name = prefix.name
        package_xml = prefix / 'share' / name / 'package.xml'
        if package_xml.is_file():
            yield name, prefix, build_type(package_xml)


def has_shared_libs(lib_dir):
    """Tell whether lib_dir directly holds shared libraries."""
    return lib_dir.is_dir() and any(
        p.is_file() and '.so' in p.name for p in lib_dir.iterdir())


def write_if_changed(path, text):
    """Write text to path atomically unless it already holds it."""
    if path.is_file() and path.read_text() == text:
        return False
    tmp = path.with_name(path.name + '.tmp')
    tmp.write_text(text)
    os.replace(tmp, path)
    return True


def main(argv=None):
    """Write the hooks, return a process exit code."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--install-base', default='install')
    parser.add_argument('-q', '--quiet', action='store_true')
    args = parser.parse_args(argv)

    if sys.prefix == sys.base_prefix:
        parser.error('run this with the venv interpreter (.venv/bin/python)')
    venv = Path(sys.prefix).resolve()
    site = Path(sysconfig.get_paths()['purelib'])
    pyver = f'python{sys.version_info.major}.{sys.version_info.minor}'
    install_base = Path(args.install_base).resolve()

    pth_paths = []
    links = {}
    prefixes = []
    for name, prefix, btype in installed_packages(install_base):
        prefixes.append(str(prefix))
        if btype == 'ament_python':
            continue  # editable-installed into the venv instead
        py_dir = prefix / 'lib' / pyver / 'site-packages'
        if py_dir.is_dir():
            pth_paths.append(str(py_dir))
        lib_dir = prefix / 'lib'
        if has_shared_libs(lib_dir):
            links[f'{LINK_PREFIX}{name}{LINK_SUFFIX}'] = lib_dir

    ament_prefix_path = os.pathsep.join(prefixes + [str(venv)])
    lines = [
        '# Written by tools/link_workspace.py (make build); do not edit.',
        *pth_paths,
        # Executed by site.py; only fills in an unset AMENT_PREFIX_PATH.
        "import os; os.environ.setdefault('AMENT_PREFIX_PATH', "
        f'{ament_prefix_path!r})',
    ]
    pth_changed = write_if_changed(site / PTH_NAME, '\n'.join(lines) + '\n')

    link_changes = []
    for entry in site.glob(f'{LINK_PREFIX}*{LINK_SUFFIX}'):
        if entry.is_symlink() and entry.name not in links:
            entry.unlink()
            link_changes.append(f'removed {entry.name}')
    for link_name, target in links.items():
        link = site / link_name
        if link.is_symlink() and Path(os.readlink(link)) == target:
            continue
        if link.is_symlink() or link.exists():
            if not link.is_symlink():
                print(f'error: {link} exists and is not a symlink', file=sys.stderr)
                return 1
            link.unlink()
        link.symlink_to(target, target_is_directory=True)
        link_changes.append(f'{link_name} -> {target}')

    if not args.quiet:
        state = 'updated' if pth_changed else 'unchanged'
        print(f'link_workspace: {site / PTH_NAME} {state} '
              f'({len(pth_paths)} path(s))')
        for change in link_changes:
            print(f'link_workspace: {change}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
