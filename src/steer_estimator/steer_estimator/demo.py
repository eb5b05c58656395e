"""``steer-demo``: the simulator and the estimator in one loop, the estimate beside the truth.

Runs the ``simulator`` and the ``estimator`` nodes together in one process
(two nodes on one executor, as a launch file would run two processes) on a
scenario with a driver switch, as fast as possible by default
(``--realtime`` for real time).  Prints one line per published profile (the
window's end in simulated time, the fit kind, the VAF and every identifiable
quantity with its error against the ground truth), finishes by itself when
the drive is over and the last window is fitted, and writes a PNG of the
estimates over time with the truth as step lines and the switch marked.

Only topics connect the nodes: the estimator sees exactly what it would see
from a separate simulator process.

Executor.  The estimator fits in its own worker thread, so the callbacks
(simulator timer, signal subscriptions) need no second executor thread.  A
``SingleThreadedExecutor`` is used: measured here (2 cores, 20 s simulated at
``batch_size`` 3), rclpy's ``MultiThreadedExecutor`` took 29 s instead of
6.7 s and its subscriptions lost 25 % of the samples (1448 of 2000 arrived),
the single-threaded one none.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import threading
import time
from typing import Dict, List, Optional

__all__ = ['main', 'run_loop', 'LoopResult']

#: Identifiable quantities of the full model, in display order.
QUANTITIES = ('G*K_p', 'G*K_c', 'K_t', 'T_I', 'T_L', 'tau_p')


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='steer-demo',
        description='Closed-loop simulator + online estimator in one process: prints the '
                    'estimate beside the ground truth as it converges and plots it.')
    parser.add_argument('--realtime', action='store_true',
                        help='run the simulator in real time (default: as fast as possible)')
    parser.add_argument('--duration', type=float, default=150.0,
                        help='simulated time [s] (default 150)')
    parser.add_argument('--scenario', default='mixed-road',
                        help='scenario (default mixed-road: random bends and wind gusts)')
    parser.add_argument('--driver', default='smooth', help='driver at the start (smooth)')
    parser.add_argument('--switch-driver', default='tight',
                        help='driver after the switch (tight)')
    parser.add_argument('--switch-time', type=float, default=60.0,
                        help='simulated time of the switch [s] (60; 0 = no switch)')
    parser.add_argument('--remnant', type=float, default=0.2,
                        help='driver remnant std [N m] (default 0.2, the simulator\'s: about '
                             '20 %% of the torque variance, like a real driver)')
    parser.add_argument('--seed', type=int, default=1, help='scenario seed (1)')
    parser.add_argument('--window', type=float, default=30.0, help='window_s [s] (30)')
    parser.add_argument('--hop', type=float, default=5.0, help='hop_s [s] (5)')
    parser.add_argument('--output', default='both', choices=('torque', 'wheel_angle', 'both'),
                        help='identified output (both)')
    parser.add_argument('--method', default='closed-loop', choices=('closed-loop', 'thesis'),
                        help='estimation method (closed-loop)')
    parser.add_argument('--population', type=int, default=0,
                        help='GA population (0: the method\'s default)')
    parser.add_argument('--generations', type=int, default=0,
                        help='GA generations (0: the method\'s default)')
    parser.add_argument('--fit-seed', type=int, default=0, help='GA seed (0)')
    parser.add_argument('--min-vaf', type=float, default=50.0, help='min_vaf [%%] (50)')
    parser.add_argument('--batch-size', type=int, default=3,
                        help='as fast as possible: samples per 10 ms tick (3: about 3x real '
                             'time, so that most hops get a fit on two cores)')
    parser.add_argument('--plot', default='out/demo_profile.png',
                        help='PNG to write (default out/demo_profile.png; "" = none)')
    parser.add_argument('--verbose', action='store_true',
                        help='also the nodes\' info logs (default: warnings and errors only)')
    return parser


class LoopResult:
    """What a loop run produced (the monitor's records)."""

    def __init__(self):
        self.profiles: List[dict] = []     # one per published estimate
        self.truths: List[dict] = []       # ground-truth changes
        self.counters: dict = {}
        self.wall_time = 0.0
        self.sim_wall_time = 0.0
        self.timed_out = False

    @property
    def origin(self) -> float:
        """Stamp [s] of simulated time 0 (the first truth; 0 as fast as possible)."""
        return self.truths[0]['since'] if self.truths else 0.0


def _stamp(t) -> float:
    return t.sec + t.nanosec * 1e-9


def _profile_record(msg) -> dict:
    values = dict(zip(msg.parameter_names, msg.values))
    stds = dict(zip(msg.parameter_names, msg.standard_errors))
    unidentifiable = dict(zip(msg.parameter_names, msg.unidentifiable))
    quantities = {}
    for name, value, std in zip(msg.combination_names, msg.combination_values,
                                msg.combination_standard_errors):
        quantities[name] = (value, std)
    for name in msg.parameter_names:
        if unidentifiable[name] or (msg.model == 'full' and name in ('K_p', 'K_c', 'K_r', 'K_t')):
            continue
        quantities[name] = (values[name], stds[name])
    return {'t': _stamp(msg.window_end), 'start': _stamp(msg.window_start), 'kind': msg.fit_kind,
            'vaf_torque': msg.vaf_torque, 'vaf_wheel_angle': msg.vaf_wheel_angle,
            'quantities': quantities, 'fit_wall_time': msg.fit_wall_time,
            'model': msg.model, 'output': msg.identified_output}


def _truth_record(msg) -> dict:
    quantities = dict(zip(msg.parameter_names, msg.values))
    quantities.update(zip(msg.combination_names, msg.combination_values))
    return {'since': _stamp(msg.window_start), 'model': msg.model, 'quantities': quantities}


def truth_at(truths: List[dict], t: float) -> Optional[dict]:
    """Return the ground truth in force at simulated time ``t``."""
    current = None
    for truth in truths:
        if truth['since'] <= t + 1e-9:
            current = truth
    return current


def format_row(profile: dict, truths: List[dict], origin: float = 0.0) -> str:
    """Format a table line: time, kind, VAF, each quantity and its error against the truth."""
    truth = truth_at(truths, profile['t'])
    changed = truth is not None and truth['since'] > profile['start'] + 1e-9
    vaf = [v for v in (profile['vaf_torque'], profile['vaf_wheel_angle']) if math.isfinite(v)]
    cells = []
    for name, (value, _) in profile['quantities'].items():
        cell = f'{name} {value:7.4g}'
        if truth is not None and name in truth['quantities'] and not changed:
            reference = truth['quantities'][name]
            cell += f' ({(value - reference) / reference * 100:+6.1f}%)'
        elif changed:
            cell += ' (switch in window)'
        cells.append(cell)
    kind = {'global': 'global', 'warm_start': 'warm'}.get(profile['kind'], profile['kind'])
    vaf_text = '/'.join(f'{v:.2f}' for v in vaf)
    return (f'{profile["t"] - origin:7.1f} s  {kind:6s}  VAF {vaf_text:>11s} %  '
            + '  '.join(cells) + f'  [{profile["fit_wall_time"]:.2f} s]')


def format_truth(truth: dict, origin: float = 0.0) -> str:
    """Format the line announcing a ground truth."""
    cells = '  '.join(f'{name} {truth["quantities"][name]:.4g}' for name in QUANTITIES
                      if name in truth['quantities'])
    return f'  truth from {truth["since"] - origin:.1f} s ({truth["model"]}): {cells}'


def run_loop(*, duration: float = 150.0, scenario: str = 'mixed-road', driver: str = 'smooth',
             switch_driver: str = 'tight', switch_time: float = 60.0, remnant: float = 0.2,
             seed: int = 1, realtime: bool = False, batch_size: int = 3,
             estimator_parameters: Optional[Dict[str, object]] = None,
             context=None, on_profile=None, on_truth=None, log_level=None,
             timeout: float = 600.0) -> LoopResult:
    """Run simulator + estimator in one executor until the drive is over and fitted.

    Parameters
    ----------
    estimator_parameters : dict, optional
        Parameter overrides of the estimator (``window_s``, ``population``, ...).
    context : rclpy.context.Context, optional
        An initialised context (tests use a private one); ``None``: the
        default context, initialised and shut down here.
    on_profile, on_truth : callable, optional
        Called with each record (see :class:`LoopResult`) as it arrives.
    timeout : float
        Wall-time limit [s]; the loop stops (and says so) when it is reached.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from steer_msgs.msg import DriverProfile
    from steer_sim.qos import PROFILE_QOS
    from steer_sim.simulator_node import SimulatorNode

    from .estimator_node import EstimatorNode, GROUND_TRUTH_TOPIC, PROFILE_TOPIC

    own_context = context is None
    if own_context:
        rclpy.init()
        context = rclpy.get_default_context()
    result = LoopResult()
    lock = threading.Lock()
    nodes = []
    executor = None
    try:
        overrides = dict(estimator_parameters or {})
        estimator = EstimatorNode(context=context, parameter_overrides=[
            Parameter(k, value=v) for k, v in overrides.items()])
        nodes.append(estimator)
        sim_parameters = {
            'driver': driver, 'scenario': scenario, 'remnant_std': float(remnant),
            'seed': int(seed), 'duration': float(duration),
            'realtime_factor': 1.0 if realtime else 0.0, 'batch_size': int(batch_size),
            'wait_for_subscribers': 1,
        }
        if switch_time > 0 and switch_driver:
            sim_parameters.update(switch_time=float(switch_time), switch_driver=switch_driver)
        simulator = SimulatorNode(context=context, parameter_overrides=[
            Parameter(k, value=v) for k, v in sim_parameters.items()])
        nodes.append(simulator)
        if log_level is not None:
            for node in nodes:
                node.get_logger().set_level(log_level)
        monitor = Node('demo_monitor', context=context)
        nodes.append(monitor)

        def profile_cb(msg):
            record = _profile_record(msg)
            with lock:
                result.profiles.append(record)
            if on_profile is not None:
                on_profile(record, result)

        def truth_cb(msg):
            record = _truth_record(msg)
            with lock:
                if any(t['since'] == record['since'] for t in result.truths):
                    return
                last = result.truths[-1] if result.truths else None
                if last is not None and last['quantities'] == record['quantities'] \
                        and last['model'] == record['model'] and record['since'] > last['since']:
                    # the same driver, restamped (real time: when the simulation starts)
                    result.truths[-1] = record
                    return
                result.truths.append(record)
                result.truths.sort(key=lambda t: t['since'])
            if on_truth is not None:
                on_truth(record, result)

        monitor.create_subscription(DriverProfile, PROFILE_TOPIC, profile_cb, PROFILE_QOS)
        monitor.create_subscription(DriverProfile, GROUND_TRUTH_TOPIC, truth_cb, PROFILE_QOS)
        executor = SingleThreadedExecutor(context=context)
        for node in nodes:
            executor.add_node(node)
        start = time.monotonic()
        deadline = start + timeout
        while context.ok() and not simulator.finished.is_set():
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() > deadline:
                break
        result.sim_wall_time = time.monotonic() - start
        # let the estimator take the last samples and fit the last due window
        settle = time.monotonic() + 1.0
        while context.ok() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() > settle and estimator.idle() and \
                    estimator.wait_idle(0.2):
                # a last spin so that the monitor gets the last profile
                end = time.monotonic() + 0.3
                while time.monotonic() < end:
                    executor.spin_once(timeout_sec=0.05)
                if estimator.idle():
                    break
        result.wall_time = time.monotonic() - start
        result.counters = estimator.counters()
        result.timed_out = time.monotonic() > deadline
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        for node in reversed(nodes):
            node.destroy_node()
        if own_context:
            rclpy.try_shutdown()
    return result


def plot_profiles(result: LoopResult, path: str, switch_time: float = 0.0,
                  title: str = '') -> None:
    """Write the estimates over time (truth as step lines, the switch marked) to ``path``."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    names = [n for n in QUANTITIES if any(n in p['quantities'] for p in result.profiles)]
    names += sorted({n for p in result.profiles for n in p['quantities']} - set(names))
    panels = len(names) + 1
    columns = 2
    rows = -(-panels // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(11, 2.3 * rows), sharex=True,
                             squeeze=False)
    flat = axes.ravel()
    origin = result.origin
    end = max([p['t'] - origin for p in result.profiles] + [switch_time + 1.0, 1.0])
    for ax, name in zip(flat, names):
        for kind, marker, label in (('global', 's', 'global fit'),
                                    ('warm_start', 'o', 'warm start')):
            points = [p for p in result.profiles if p['kind'] == kind and name in p['quantities']]
            if not points:
                continue
            t = [p['t'] - origin for p in points]
            v = [p['quantities'][name][0] for p in points]
            e = [p['quantities'][name][1] for p in points]
            e = [x if math.isfinite(x) else 0.0 for x in e]
            ax.errorbar(t, v, yerr=e, fmt=marker, ms=4, capsize=2, label=label,
                        color='tab:red' if kind == 'global' else 'tab:blue')
        steps_t, steps_v = [], []
        for i, truth in enumerate(result.truths):
            if name not in truth['quantities']:
                continue
            until = (result.truths[i + 1]['since'] - origin if i + 1 < len(result.truths)
                     else end)
            steps_t += [truth['since'] - origin, until]
            steps_v += [truth['quantities'][name]] * 2
        if steps_t:
            ax.plot(steps_t, steps_v, 'k-', lw=1.5, label='truth')
        if switch_time > 0:
            ax.axvline(switch_time, color='tab:gray', ls='--', lw=1)
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    ax = flat[len(names)]
    for key, label, color in (('vaf_torque', 'VAF torque', 'tab:green'),
                              ('vaf_wheel_angle', 'VAF wheel angle', 'tab:purple')):
        points = [(p['t'] - origin, p[key]) for p in result.profiles if math.isfinite(p[key])]
        if points:
            ax.plot(*zip(*points), '.-', label=label, color=color)
    if switch_time > 0:
        ax.axvline(switch_time, color='tab:gray', ls='--', lw=1, label='driver switch')
    ax.set_ylabel('VAF [%]')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc='lower left')
    for extra in flat[len(names) + 1:]:
        extra.set_visible(False)
    for ax in flat[max(0, len(names) + 1 - columns):len(names) + 1]:
        ax.xaxis.set_tick_params(labelbottom=True)
        ax.set_xlabel('end of window, simulated time [s]')
    flat[0].legend(fontsize=7, loc='best')
    fig.suptitle(title or 'online estimate (markers, 1-sigma bars) vs ground truth (line)')
    fig.tight_layout()
    directory = os.path.dirname(path)
    if directory:
        os.makedirs(directory, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _summary(result: LoopResult, switch_time: float) -> List[str]:
    """Summarize the accuracy of the last profile before and after the switch."""
    lines = []
    origin = result.origin
    if switch_time > 0:
        phases = [('before the switch', lambda p: p['t'] - origin <= switch_time),
                  ('after the switch', lambda p: p['start'] - origin >= switch_time)]
    else:
        phases = [('last profile', lambda p: True)]
    for label, keep in phases:
        candidates = [p for p in result.profiles if keep(p)]
        if not candidates:
            lines.append(f'  {label}: no profile published')
            continue
        last = candidates[-1]
        truth = truth_at(result.truths, last['t'])
        if truth is None:
            continue
        errors = {n: (v - truth['quantities'][n]) / truth['quantities'][n] * 100
                  for n, (v, _) in last['quantities'].items() if n in truth['quantities']}
        worst = max(errors, key=lambda n: abs(errors[n])) if errors else None
        cells = ', '.join(f'{n} {e:+.1f}%' for n, e in errors.items())
        lines.append(f'  {label} (window ending {last["t"] - origin:.0f} s): {cells}'
                     + (f'; worst {worst} {errors[worst]:+.1f}%' if worst else ''))
    return lines


def main(argv: Optional[list] = None) -> int:
    """Run the demo loop; return the exit code."""
    args = _parser().parse_args(argv)
    from rclpy.logging import LoggingSeverity
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    switch_time = args.switch_time if args.switch_driver else 0.0
    print(f'steer-demo: {args.driver} -> {args.switch_driver} at {switch_time:g} s on '
          f'{args.scenario}, remnant {args.remnant:g} N m, {args.duration:g} s '
          f'{"in real time" if args.realtime else "as fast as possible"}; estimator: window '
          f'{args.window:g} s, hop {args.hop:g} s, method {args.method}, GA '
          f'{args.population or "default"} x {args.generations or "default"}', flush=True)

    def on_truth(record, result):
        if record in result.truths:        # not a restamped repeat of the same driver
            print(format_truth(record, result.origin), flush=True)

    def on_profile(record, result):
        print(format_row(record, result.truths, result.origin), flush=True)

    parameters = {'window_s': args.window, 'hop_s': args.hop, 'output': args.output,
                  'method': args.method, 'population': args.population,
                  'generations': args.generations, 'seed': args.fit_seed,
                  'min_vaf': args.min_vaf}
    try:
        result = run_loop(duration=args.duration, scenario=args.scenario, driver=args.driver,
                          switch_driver=args.switch_driver, switch_time=switch_time,
                          remnant=args.remnant, seed=args.seed, realtime=args.realtime,
                          batch_size=args.batch_size, estimator_parameters=parameters,
                          on_profile=on_profile, on_truth=on_truth,
                          log_level=None if args.verbose else LoggingSeverity.WARN)
    except KeyboardInterrupt:
        print('interrupted', file=sys.stderr)
        return 130
    except ValueError as exc:
        print(f'steer-demo: {exc}', file=sys.stderr)
        return 2
    counters = result.counters
    fit_times = sorted(p['fit_wall_time'] for p in result.profiles)
    print(f'done: {len(result.profiles)} profiles published ({counters.get("global_fits", 0)} '
          f'global, {counters.get("warm_start_fits", 0)} warm-start fits; '
          f'{counters.get("global_refits", 0)} global refit(s) triggered by a VAF drop, '
          f'{counters.get("fits_rejected", 0)} rejected, {counters.get("skipped_windows", 0)} '
          f'stale hops skipped) in {result.wall_time:.1f} s wall')
    if fit_times:
        print(f'  fit wall time: median {fit_times[len(fit_times) // 2]:.2f} s, '
              f'max {fit_times[-1]:.2f} s')
    for line in _summary(result, switch_time):
        print(line)
    if args.plot:
        plot_profiles(result, args.plot, switch_time,
                      f'{args.driver} -> {args.switch_driver} at {switch_time:g} s, '
                      f'{args.scenario}, remnant {args.remnant:g} N m')
        print(f'wrote {args.plot}')
    return 0 if result.profiles else 1


if __name__ == '__main__':
    sys.exit(main())
