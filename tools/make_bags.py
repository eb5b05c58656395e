#!/usr/bin/env python3
"""Regenerate the shipped bags under ``bags/`` and ``bags/README.md`` (``make bags``).

Every bag is simulated with fixed seeds and written with a fixed start time
(2016-01-01T00:00:00Z), so two runs on the same software stack give
byte-identical files (``--check`` verifies that the committed ones are).

    python tools/make_bags.py                 # all bags + README into bags/
    python tools/make_bags.py --only demo_drive_switch --out /tmp/b
    python tools/make_bags.py --check         # regenerate in a temp dir, compare bytes
    python tools/make_bags.py --list
"""

from __future__ import annotations

import argparse
import dataclasses
import filecmp
import os
import sys
import tempfile
from pathlib import Path
from typing import Optional, Tuple

REPO = Path(__file__).resolve().parents[1]

try:
    import steer_common.bags  # noqa: F401
except ImportError:  # not installed yet: run from the source tree
    sys.path[:0] = [str(REPO / 'src' / 'steer_model'), str(REPO / 'src' / 'steer_sim')]

from steer_model.salvucci_gray import SalvucciGrayParameters  # noqa: E402
from steer_model.scenarios import make_scenario  # noqa: E402
from steer_model.vehicles import load_vehicle  # noqa: E402
from steer_common.bags import _profile_from_message, BagReader, BagTopics, \
    DEFAULT_START_TIME_NS, bag_info, PROFILE_TYPE, SCALAR_TYPE, write_bag  # noqa: E402
from steer_sim.record import identification_data, simulate_closed_loop  # noqa: E402

DT = 0.01
SCALAR = SCALAR_TYPE
PROFILE = PROFILE_TYPE


@dataclasses.dataclass(frozen=True)
class BagSpec:
    """One shipped bag."""

    name: str
    kind: str                 # 'ident' or 'closed'
    driver: str
    scenario: str
    duration: float
    seed: int
    summary: str
    remnant: float = 0.0
    reference_driver: str = 'smooth'
    switch: Optional[Tuple[float, str]] = None
    vehicle: str = 'thesis-sedan'
    sensors: bool = False          # speed and the vehicle sensors, with a real car's noise
    wind_lever_arm: float = 0.0

    def generate(self):
        """(table, ground truth) of this bag."""
        if self.kind == 'ident':
            return identification_data(self.driver, self.scenario, self.reference_driver,
                                       self.duration, DT, self.seed)
        time, driver = self.switch or (0.0, '')
        if not self.sensors:
            return simulate_closed_loop(self.driver, self.scenario, self.duration, DT,
                                        self.seed, self.remnant, time, driver)
        from steer_sim.simulation import REALISTIC_NOISE
        return simulate_closed_loop(self.driver, self.scenario, self.duration, DT, self.seed,
                                    self.remnant, time, driver, vehicle=self.vehicle,
                                    wind_lever_arm=self.wind_lever_arm, noise=REALISTIC_NOISE,
                                    sensors=True)

    def custom_data(self) -> dict:
        """``custom_data`` of the bag's metadata.yaml."""
        data = {'steer.bag': self.name, 'steer.summary': self.summary,
                'steer.source': ('identification structure' if self.kind == 'ident'
                                 else 'closed loop'),
                'steer.driver': self.driver, 'steer.scenario': self.scenario,
                'steer.duration': f'{self.duration:g}', 'steer.dt': f'{DT:g}',
                'steer.seed': str(self.seed)}
        if self.kind == 'ident':
            data['steer.reference_driver'] = self.reference_driver
        else:
            data['steer.remnant_std'] = f'{self.remnant:g}'
        if self.switch:
            data['steer.switch'] = f'{self.switch[1]} at {self.switch[0]:g} s'
        if self.sensors:
            data['steer.sensor_noise'] = 'realistic'
            data['steer.wind_lever_arm'] = f'{self.wind_lever_arm:g}'
        data['steer.generator'] = 'tools/make_bags.py'
        return data


def _catalog():
    bags = [BagSpec('thesis_step1_table-2-2', 'ident', 'table-2-2', 'curvy-road', 50.0, 0,
                    'thesis step 1: identification structure with the Table 2-2 set (full '
                    'model)')]
    for k in range(1, 6):
        bags.append(BagSpec(f'thesis_simplified_set-{k}', 'ident', f'table-3-3-set-{k}',
                            'curvy-road', 50.0, 0,
                            f'thesis Table 3-3 set {k}: identification structure with the '
                            'simplified model'))
    bags.append(BagSpec('thesis_step2_salvucci-gray', 'closed', 'salvucci-gray', 'curvy-road',
                        60.0, 1, 'thesis step 2: closed loop with the different driver model '
                        '(Salvucci & Gray two-point steering) and remnant', remnant=0.2))
    bags.append(BagSpec('demo_drive_switch', 'closed', 'smooth', 'mixed-road', 120.0, 1,
                        'demo drive: closed loop on the mixed road with remnant; driver '
                        'smooth, switching to tight at 60 s', remnant=0.2,
                        switch=(60.0, 'tight')))
    bags.append(BagSpec('compact_speed_sensors', 'closed', 'relaxed', 'mixed-road-speed', 90.0,
                        2, 'another car at a speed that changes: the compact hatchback on the '
                        'mixed road at 10 to 30 m/s, with speed, yaw rate, heading error and '
                        'lateral acceleration measured (a real car\'s sensor noise on every '
                        'signal) and gusts 0.3 m ahead of the centre of gravity',
                        remnant=0.1, vehicle='compact-hatchback', sensors=True,
                        wind_lever_arm=0.3))
    return {b.name: b for b in bags}


CATALOG = _catalog()


def make_bag(spec: BagSpec, out: Path) -> Path:
    """Generate one bag into ``out/<name>`` (replacing it); return its path."""
    table, truth = spec.generate()
    path = out / spec.name
    vehicle = load_vehicle(spec.vehicle).parameters
    speed = (make_scenario(spec.scenario).speed if spec.vehicle == 'thesis-sedan'
             else vehicle.V_x)
    write_bag(path, table, truth, start_time_ns=DEFAULT_START_TIME_NS, speed=speed,
              custom_data=spec.custom_data(), overwrite=True, vehicle=vehicle)
    return path


# ---------------------------------------------------------------------------- README

def _fmt(value: float) -> str:
    return f'{value:.6g}'


def _driver_text(spec: BagSpec, profile) -> str:
    if profile is None or not profile.parameter_names:
        if spec.driver == 'salvucci-gray':
            p = SalvucciGrayParameters()
            return ('Salvucci & Gray defaults: ' + ', '.join(
                f'{f.name} = {_fmt(getattr(p, f.name))}' for f in dataclasses.fields(p)))
        return spec.driver
    values = ', '.join(f'{n} = {_fmt(v)}' for n, v in zip(profile.parameter_names,
                                                          profile.values))
    combos = ', '.join(f'{n} = {_fmt(v)}' for n, v in zip(profile.combination_names,
                                                          profile.combination_values))
    return f'{profile.model} model: {values}' + (f' (identifiable: {combos})' if combos else '')


def _bag_section(spec: BagSpec, path: Path) -> str:
    topics = BagTopics()
    with BagReader(path) as bag:
        info = bag.info
        truth = [m.message for m in bag.messages([topics.ground_truth])]
    samples = info.topics[topics.torque].message_count
    size = sum(os.path.getsize(f) for f in info.storage_files)
    scenario = make_scenario(spec.scenario)
    lines = [f'### `{spec.name}`', '', spec.summary[0].upper() + spec.summary[1:] + '.', '']
    if spec.kind == 'ident':
        lines += [
            f'- structure: identification structure (thesis Eq. 2-22/2-23), inputs curvature '
            f'and lateral error, outputs torque and wheel angle of the `{spec.driver}` set',
            f'- curvature: scenario `{spec.scenario}` ({scenario.description})',
            f'- lateral error: the reference lateral error of the closed-loop-stable '
            f'`{spec.reference_driver}` profile driving the same road without remnant '
            '(the thesis\'s sets are not closed-loop stable, so they cannot produce their own; '
            'cf. `steer_model.datasets.thesis_step1_data`)',
            '- noise: none (torque and wheel angle are the model\'s exact response)']
    else:
        lines += [f'- structure: closed-loop lane keeping (`steer_sim.simulation.'
                  f'ClosedLoopSimulation`), scenario `{spec.scenario}` ({scenario.description})',
                  f'- remnant: {spec.remnant:g} N·m std (2 Hz low-pass white noise), seed '
                  f'{spec.seed}']
        if spec.sensors:
            lines += [f'- vehicle `{spec.vehicle}` (recorded in `metadata.yaml`, so `steer-fit` '
                      'needs no `--vehicle`); speed, yaw rate, heading error and lateral '
                      'acceleration on their topics; white noise of a real car\'s sensors on '
                      'every signal (`steer_sim.simulation.REALISTIC_NOISE`: lateral error '
                      '1 cm, wheel angle 1 mrad, torque 0.02 N·m, yaw rate 2 mrad/s, heading '
                      '2 mrad, speed 0.05 m/s, lateral acceleration 0.05 m/s², curvature '
                      '1e-5 1/m); the gusts act '
                      f'{spec.wind_lever_arm:g} m ahead of the centre of gravity']
        if scenario.default_duration < spec.duration:
            lines.append(f'- the road repeats after {scenario.default_duration:g} s; '
                         'the remnant (and gusts) of each further period use a seed derived '
                         'from the bag\'s seed')
    lines.append(f'- seed {spec.seed}, dt {DT:g} s ({1 / DT:g} Hz), duration {spec.duration:g} s '
                 f'({samples} samples, stamps 0 … {info.duration:g} s after the start time)')
    for message in truth:
        profile = _profile_from_message(message, (
            message.header.stamp.sec * 10**9 + message.header.stamp.nanosec
            - info.start_time_ns) / 1e9)
        label = 'driver' if profile.time == 0 else f'from {profile.time:g} s'
        lines.append(f'- {label}: `{_truth_name(spec, profile)}` — {_driver_text(spec, profile)}')
    if not truth:
        lines.append(f'- driver: `{spec.driver}` (no ground-truth profile)')
    lines += ['', f'{info.message_count} messages, {size / 1e6:.2f} MB '
              f'(`{Path(info.storage_files[0]).name}`):', '',
              '| topic | type | messages |', '|---|---|---|']
    for topic in info.topics.values():
        lines.append(f'| `{topic.name}` | `{topic.msgtype}` | {topic.message_count} |')
    return '\n'.join(lines) + '\n'


def _truth_name(spec: BagSpec, profile) -> str:
    if spec.switch and profile.time and profile.time >= spec.switch[0]:
        return spec.switch[1]
    return spec.driver


def readme_text(out: Path) -> str:
    """Compose ``README.md`` for the catalog's bags in ``out``."""
    topics = BagTopics()
    sections = [_bag_section(spec, out / spec.name) for spec in CATALOG.values()]
    signal_qos = 'best effort, volatile, keep last 1000'
    rows = [('topic', 'type', 'unit', 'offered QoS'), ('---',) * 4,
            (topics.curvature, SCALAR, '1/m', signal_qos),
            (topics.lateral_error, SCALAR, 'm', signal_qos),
            (topics.torque, SCALAR, 'N·m (driver torque incl. remnant)', signal_qos),
            (topics.wheel_angle, SCALAR, 'rad (steering-wheel angle)', signal_qos),
            (topics.speed, SCALAR, 'm/s (where recorded)', signal_qos),
            (topics.yaw_rate, SCALAR, 'rad/s (where recorded)', signal_qos),
            (topics.heading_error, SCALAR, 'rad, heading to the lane (where recorded)',
             signal_qos),
            (topics.lateral_acceleration, SCALAR, 'm/s² (where recorded)', signal_qos),
            (topics.ground_truth, PROFILE, 'SI per parameter',
             'reliable, transient local, keep last 10')]
    format_table = '\n'.join('| ' + ' | '.join(
        cell if i > 1 or cell in ('---', 'topic', 'type') else f'`{cell}`'
        for i, cell in enumerate(row)) + ' |' for row in rows)
    text = f"""# Shipped bags

Generated by `tools/make_bags.py` (`make bags`); do not edit by hand.  Each
directory is a standard rosbag2 bag (format version 9, MCAP storage with zstd-compressed
chunks, one `.mcap` file plus `metadata.yaml`) written with rosbags, so it plays with
`ros2 bag play bags/<name>` on any ROS 2 Jazzy install that has `steer_msgs`, and reads with
`steer_common.bags.read_bag` (or rosbags' `AnyReader`, or `mcap` with `mcap_ros2`).

## Format

{format_table}

- Left positive (REP 103), SI units; see `docs/model.md`.
- One message per sample and signal.  `header.stamp` = start time + t with the start time
  fixed at {DEFAULT_START_TIME_NS // 10**9} s (2016-01-01T00:00:00Z); the bag's receive time of
  every message equals its header stamp, so `ros2 bag play` reproduces the sample timing.
- The vehicle: `metadata.yaml`'s `custom_data` `steer.vehicle` holds the car as JSON
  (`steer_model.vehicles`), so `steer-fit BAG` fits with the car that drove.
- Ground truth: a `DriverProfile` with `source = ground_truth`, `fit_kind = none` at the start
  (and at a driver switch, stamped with the first sample of the new driver), laid out as the
  simulator publishes it: parameter names and values (zero standard errors), the identifiable
  combinations `G*K_p, G*K_c, K_t` at the profile's `reference_speed` (25 m/s for the thesis's
  car; for a simplified set, those of the equivalent full driver with the tuned reference
  K_r = 2.46, K_t = 6.15), VAFs NaN.  The Salvucci & Gray driver
  is not the cybernetic model: its profile has model `salvucci-gray` and empty parameter lists.
- The MCAP files carry CRC-32 checksums (chunks, data section, summary); `read_bag` checks them.

## Bags

{chr(10).join(sections)}
## Regenerating

    make bags                      # or: .venv/bin/python tools/make_bags.py
    .venv/bin/python tools/make_bags.py --check   # are the committed bags current?

The output is deterministic: fixed seeds and start time, and rosbags writes no wall-clock
time or host data, so two runs on the same software stack give byte-identical files.  A
different rosbags version changes the MCAP header's library string, a different zstd
library may compress differently, and different numerical libraries may change the last
bits of the simulated values; the tests compare the decoded messages of a regenerated bag
with the shipped one (to 1e-9 relative) rather than the bytes.
"""
    return text


def write_readme(out: Path) -> Path:
    """Write ``out/README.md`` from the catalog and the bags in ``out``."""
    text = readme_text(out)
    path = out / 'README.md'
    tmp = path.with_name(f'.README.md.tmp{os.getpid()}')
    tmp.write_text(text, encoding='utf-8')
    os.replace(tmp, path)
    return path


# ---------------------------------------------------------------------------- main

def _compare(a: Path, b: Path) -> list:
    """Files that differ between two bag trees (names relative to them)."""
    different = []
    names = sorted({p.relative_to(a) for p in a.rglob('*') if p.is_file()}
                   | {p.relative_to(b) for p in b.rglob('*') if p.is_file()})
    for name in names:
        if not ((a / name).is_file() and (b / name).is_file()
                and filecmp.cmp(a / name, b / name, shallow=False)):
            different.append(str(name))
    return different


def main(argv=None) -> int:
    """Entry point; returns the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--out', type=Path, default=REPO / 'bags',
                        help='output directory (default: bags/ of the repository)')
    parser.add_argument('--only', action='append', default=[], metavar='NAME',
                        help='generate only this bag (repeatable; README not rewritten)')
    parser.add_argument('--check', action='store_true',
                        help='regenerate into a temporary directory and compare the bytes '
                        'with --out (exit 1 when they differ)')
    parser.add_argument('--list', action='store_true', help='list the bags and exit')
    args = parser.parse_args(argv)
    if args.list:
        for spec in CATALOG.values():
            print(f'{spec.name:28s} {spec.summary}')
        return 0
    unknown = [n for n in args.only if n not in CATALOG]
    if unknown:
        print(f'make_bags: error: unknown bag {", ".join(unknown)} '
              f'(known: {", ".join(CATALOG)})', file=sys.stderr)
        return 2
    specs = [CATALOG[n] for n in args.only] if args.only else list(CATALOG.values())
    if args.check:
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            for spec in specs:
                make_bag(spec, tmp)
            if not args.only:
                write_readme(tmp)
            different = []
            for spec in specs:
                changed = _compare(tmp / spec.name, args.out / spec.name)
                different += [f'{spec.name}/{n}' for n in changed]
            if not args.only and not filecmp.cmp(tmp / 'README.md', args.out / 'README.md',
                                                 shallow=False):
                different.append('README.md')
        if different:
            print('make_bags: not current: ' + ', '.join(different), file=sys.stderr)
            return 1
        print(f'make_bags: {len(specs)} bag(s) in {args.out} are current (byte-identical)')
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    for spec in specs:
        path = make_bag(spec, args.out)
        info = bag_info(path)
        size = sum(os.path.getsize(f) for f in info.storage_files)
        print(f'wrote {path}: {info.message_count} messages, {size / 1e6:.2f} MB')
    if not args.only:
        print(f'wrote {write_readme(args.out)}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
