#!/usr/bin/env python3
"""
Rewrite the build-host paths baked into the ROS wheels' CMake files.

The ROS 2 Jazzy wheels on PyPI were built in a manylinux container, so their
exported CMake targets (``share/**/*.cmake``, e.g.
``export_std_msgs__rosidl_generator_pyExport.cmake``) name
``/opt/python/cp311-cp311/include/python3.11`` and
``/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include``.
CMake refuses to generate a message package that depends on such a target,
because those directories do not exist here.

This script rewrites the two prefixes to this machine's Python include dir and
the venv's numpy include dir. It only touches ``<venv>/share/**/*.cmake`` and
is idempotent: a second run finds nothing to change.

Run it with the venv's interpreter (so that sysconfig/numpy are the venv's)::

    .venv/bin/python tools/fix_venv_cmake.py [--venv .venv] [--check]
"""

import argparse
import os
import re
import sys
import sysconfig
from pathlib import Path

# /opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include
NUMPY_RE = re.compile(
    r'/opt/python/cp3\d+-cp3\d+t?/lib/python3\.\d+t?/site-packages/'
    r'numpy/(?:_core|core)/include')
# /opt/python/cp311-cp311/include/python3.11
PYINC_RE = re.compile(r'/opt/python/cp3\d+-cp3\d+t?/include/python3\.\d+t?')


def main(argv=None):
    """Rewrite the paths, return a process exit code."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument(
        '--venv', default=sys.prefix,
        help='the venv to fix (default: the running interpreter\'s, %(default)s)')
    parser.add_argument(
        '--check', action='store_true',
        help='only report files that would change; exit 1 if there are any')
    parser.add_argument('-q', '--quiet', action='store_true')
    args = parser.parse_args(argv)

    venv = Path(args.venv).resolve()
    if not (venv / 'pyvenv.cfg').is_file():
        parser.error(f'{venv} is not a venv (no pyvenv.cfg); refusing to touch it')
    share = venv / 'share'
    if not share.is_dir():
        parser.error(f'{share} does not exist: are the ROS wheels installed?')

    py_include = sysconfig.get_paths()['include']
    if not (Path(py_include) / 'Python.h').is_file():
        print(f'error: {py_include}/Python.h not found; the Python headers '
              'are needed to build message packages', file=sys.stderr)
        return 2
    try:
        import numpy
    except ImportError:
        print('error: numpy is not importable; run this with the venv python',
              file=sys.stderr)
        return 2
    np_include = numpy.get_include()
    if not Path(np_include).resolve().is_relative_to(venv):
        print(f'error: numpy include {np_include} is outside {venv}; run '
              'this with the venv python', file=sys.stderr)
        return 2

    changed = []
    for path in sorted(share.rglob('*.cmake')):
        # never follow a link out of the venv
        if path.is_symlink() or not path.is_file():
            continue
        if not path.resolve().is_relative_to(venv):
            continue
        text = path.read_text(encoding='utf-8', errors='surrogateescape')
        if '/opt/python/' not in text:
            continue
        new = NUMPY_RE.sub(np_include, text)
        new = PYINC_RE.sub(py_include, new)
        if new != text:
            changed.append(path)
            if not args.check:
                tmp = path.with_name(path.name + '.steer-tmp')
                tmp.write_text(new, encoding='utf-8', errors='surrogateescape')
                os.replace(tmp, path)

    verb = 'would rewrite' if args.check else 'rewrote'
    if changed and not args.quiet:
        print(f'fix_venv_cmake: {verb} {len(changed)} file(s) under {share}')
        for path in changed:
            print(f'  {path.relative_to(venv)}')
    elif not args.quiet:
        print('fix_venv_cmake: nothing to do')
    leftover = [p for p in share.rglob('*.cmake')
                if p.is_file() and '/opt/python/' in p.read_text(errors='replace')]
    if leftover and not args.check:
        print('warning: /opt/python still named in:', file=sys.stderr)
        for path in leftover:
            print(f'  {path}', file=sys.stderr)
    return 1 if (args.check and changed) else 0


if __name__ == '__main__':
    sys.exit(main())
