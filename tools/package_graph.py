#!/usr/bin/env python3
"""
Draw the workspace's packages and their run-time dependencies (package.xml) as a PNG.

Each package under src/ is a box, on a floor above everything it depends on;
an arrow A -> B is an ``<exec_depend>``, ``<depend>`` or ``<build_depend>`` of
A on B (workspace packages only), left out where B is reached through another
of A's dependencies (so the picture shows the transitive reduction). The
packages a car needs for the onboard estimator (``steer_estimator`` and what it
depends on) are drawn dark.

Usage::

    .venv/bin/python tools/package_graph.py [--out docs/packages.png]
"""

import argparse
import os
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

ONBOARD = 'steer_estimator'


def packages(src):
    """Return {name: (set of workspace dependencies, description)} of the packages in src."""
    found = {}
    for xml in sorted(Path(src).glob('*/package.xml')):
        root = ET.parse(xml).getroot()
        deps = {e.text.strip() for tag in ('exec_depend', 'depend', 'build_depend')
                for e in root.findall(tag)}
        found[root.findtext('name').strip()] = deps
    return {name: deps & set(found) for name, deps in found.items()}


def floors(graph):
    """Floor of each package: 0 for no dependency, else one above its highest dependency."""
    floor = {}

    def visit(name, trail=()):
        if name in trail:
            raise SystemExit(f'package_graph: dependency cycle through {name}')
        if name not in floor:
            floor[name] = 1 + max((visit(d, trail + (name,)) for d in graph[name]),
                                  default=-1)
        return floor[name]
    for name in graph:
        visit(name)
    return floor


def closure(graph, name):
    """``name`` and everything it depends on."""
    seen, todo = set(), [name]
    while todo:
        item = todo.pop()
        if item not in seen:
            seen.add(item)
            todo += sorted(graph[item])
    return seen


def reduction(graph):
    """The arrows of ``graph`` that no path through another dependency implies."""
    return {name: {dep for dep in deps
                   if not any(dep in closure(graph, other) for other in deps - {dep})}
            for name, deps in graph.items()}


def draw(graph, out):
    """Write the picture to ``out``."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

    floor = floors(graph)
    onboard = closure(graph, ONBOARD) if ONBOARD in graph else set()
    rows = {}
    for name in sorted(graph, key=lambda n: (floor[n], n)):
        rows.setdefault(floor[name], []).append(name)
    width, height = 2.3, 0.55
    position = {}
    for level, names in rows.items():
        span = 2.8 * (len(names) - 1)
        for i, name in enumerate(sorted(names, key=lambda n: (n not in onboard, n))):
            position[name] = (2.8 * i - span / 2, 1.6 * level)
    fig, ax = plt.subplots(figsize=(10, 1.6 * len(rows) + 1.0))
    for name, (x, y) in position.items():
        dark = name in onboard
        ax.add_patch(FancyBboxPatch((x - width / 2, y - height / 2), width, height,
                                    boxstyle='round,pad=0.04', linewidth=1.2,
                                    facecolor='#31567a' if dark else '#dce6f0',
                                    edgecolor='#1d3347'))
        ax.text(x, y, name, ha='center', va='center', fontsize=11,
                color='white' if dark else '#1d3347')
    for name, deps in reduction(graph).items():
        for dep in sorted(deps):
            (x0, y0), (x1, y1) = position[name], position[dep]
            ax.add_patch(FancyArrowPatch((x0, y0 - height / 2 - 0.04),
                                         (x1, y1 + height / 2 + 0.04),
                                         arrowstyle='-|>', mutation_scale=12, linewidth=0.9,
                                         color='#1d3347' if name in onboard else '#7d8fa3',
                                         shrinkA=0, shrinkB=0))
    xs = [x for x, _ in position.values()]
    ax.set_xlim(min(xs) - width, max(xs) + width)
    ax.set_ylim(-0.8, 1.6 * max(rows) + 0.8)
    ax.set_axis_off()
    ax.set_title('steer packages: an arrow is a package.xml run-time dependency (those implied '
                 'through another are left out);\n'
                 f'dark: {ONBOARD} and what it needs on a car', fontsize=10)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    fig.savefig(out, dpi=100, metadata={'Software': None})
    plt.close(fig)


def main(argv=None):
    """Draw the graph; return a process exit code."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--src', default='src')
    parser.add_argument('--out', default='docs/packages.png')
    args = parser.parse_args(argv)
    graph = packages(args.src)
    if not graph:
        print(f'package_graph: no package.xml under {args.src}/', file=sys.stderr)
        return 2
    draw(graph, args.out)
    print(f'wrote {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
