#!/usr/bin/env python3
"""
Install every ament_python package under src/ into the venv, editable.

A package is a directory with a ``package.xml`` whose ``<export><build_type>``
is ``ament_python`` and a ``setup.py`` (directories holding ``COLCON_IGNORE``
or ``AMENT_IGNORE`` are skipped, as colcon does). Each is installed with::

    <venv>/bin/python -m pip install --no-deps --no-build-isolation -e src/PKG

so its console scripts land in ``<venv>/bin`` and its code is imported from
the source tree. A package is reinstalled only when its packaging files
(setup.py, setup.cfg, pyproject.toml, package.xml) or its set of Python
package directories change, or its distribution
has gone missing from the venv; the hashes live in ``<venv>/.steer-editable/``.
After that, a package whose console scripts are missing from ``<venv>/bin``
is installed again: a script that moved from one package to another (e.g.
``steer-demo`` from steer_estimator to steer_bringup) is deleted when the
package that had it is reinstalled, which may come after the new owner.

Usage::

    .venv/bin/python tools/install_editable.py [--src src] [--force]
"""

import argparse
import hashlib
import importlib.metadata
import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

PACKAGING_FILES = ('setup.py', 'setup.cfg', 'pyproject.toml', 'package.xml')
IGNORE_MARKERS = ('COLCON_IGNORE', 'AMENT_IGNORE', 'CATKIN_IGNORE')


def find_ament_python_packages(src):
    """Return {name: path} of the ament_python packages below src."""
    found = {}
    for dirpath, dirnames, filenames in os.walk(src):
        dirnames[:] = sorted(
            d for d in dirnames
            if not d.startswith('.') and d != '__pycache__'
            and not d.endswith('.egg-info'))
        if any(m in filenames for m in IGNORE_MARKERS):
            dirnames[:] = []
            continue
        if 'package.xml' not in filenames:
            continue
        dirnames[:] = []  # packages do not nest
        path = Path(dirpath)
        try:
            root = ET.parse(path / 'package.xml').getroot()
        except ET.ParseError as exc:
            print(f'install_editable: skipping {path}: bad package.xml: {exc}',
                  file=sys.stderr)
            continue
        node = root.find('export/build_type')
        btype = (node.text or '').strip() if node is not None else ''
        if btype == 'ament_python' and (path / 'setup.py').is_file():
            name = (root.findtext('name') or path.name).strip()
            found[name] = path
    return found


def packaging_hash(path):
    """Hash the files whose change requires a reinstall."""
    digest = hashlib.sha256()
    for name in PACKAGING_FILES:
        file = path / name
        if file.is_file():
            digest.update(name.encode() + b'\0' + file.read_bytes() + b'\0')
    digest.update(str(path.resolve()).encode())
    # setuptools' editable finder maps the packages that existed at install
    # time: a package directory that appears later (or an __init__.py added
    # to it) needs a reinstall too.
    for init in sorted(path.rglob('__init__.py')):
        relative = init.parent.relative_to(path)
        if relative.parts and relative.parts[0] not in ('test', 'build'):
            digest.update(b'pkg\0' + str(relative).encode() + b'\0')
    return digest.hexdigest()


def is_installed(path):
    """Tell whether this venv has an editable install of the project at path."""
    return installed_distribution(path) is not None


def installed_distribution(path):
    """Return the venv's editable distribution of the project at path, or None."""
    wanted = path.resolve().as_uri()
    for dist in importlib.metadata.distributions():
        text = dist.read_text('direct_url.json')
        if not text:
            continue
        try:
            info = json.loads(text)
        except ValueError:
            continue
        if (info.get('url', '').rstrip('/') == wanted
                and info.get('dir_info', {}).get('editable')):
            return dist
    return None


def missing_scripts(path):
    """Return the console scripts of the project at path that are not in <venv>/bin."""
    dist = installed_distribution(path)
    if dist is None:
        return ['(not installed)']
    bin_dir = Path(sys.prefix) / 'bin'
    return sorted(ep.name for ep in dist.entry_points
                  if ep.group == 'console_scripts' and not (bin_dir / ep.name).exists())


def install(name, path, stamp, digest):
    """pip install -e path; return pip's exit code (the stamp is written on success)."""
    print(f'install_editable: pip install -e {path}')
    stamp.unlink(missing_ok=True)
    cmd = [sys.executable, '-m', 'pip', 'install', '--quiet',
           '--disable-pip-version-check', '--no-deps',
           '--no-build-isolation', '-e', str(path)]
    result = subprocess.run(cmd)
    if result.returncode != 0:
        print(f'install_editable: FAILED for {name} ({path})',
              file=sys.stderr)
        return result.returncode
    stamp.write_text(digest + '\n')
    return 0


def main(argv=None):
    """Install what is out of date, return a process exit code."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--src', default='src')
    parser.add_argument('--force', action='store_true',
                        help='reinstall even when nothing changed')
    args = parser.parse_args(argv)

    if sys.prefix == sys.base_prefix:
        parser.error('run this with the venv interpreter (.venv/bin/python)')
    stamp_dir = Path(sys.prefix) / '.steer-editable'
    stamp_dir.mkdir(exist_ok=True)

    packages = find_ament_python_packages(args.src)
    if not packages:
        print('install_editable: no ament_python packages under '
              f'{args.src}/')
        return 0
    for name, path in sorted(packages.items()):
        stamp = stamp_dir / f'{name}.sha256'
        digest = packaging_hash(path)
        if (not args.force and stamp.is_file()
                and stamp.read_text().strip() == digest and is_installed(path)):
            print(f'install_editable: {name} up to date')
            continue
        rc = install(name, path, stamp, digest)
        if rc != 0:
            return rc
    for name, path in sorted(packages.items()):
        missing = missing_scripts(path)
        if missing:
            print(f'install_editable: {name}: missing from {Path(sys.prefix) / "bin"}: '
                  f'{", ".join(missing)}')
            rc = install(name, path, stamp_dir / f'{name}.sha256', packaging_hash(path))
            if rc != 0:
                return rc
    return 0


if __name__ == '__main__':
    sys.exit(main())
