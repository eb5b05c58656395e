"""Accuracy against remnant: Monte Carlo of both methods on closed-loop drives.

Every human adds remnant (control noise, 10 to 40 % of the torque
variance) and wind pushes the car; a number measured only on noise-free data
says little about a user's data.  :func:`run_accuracy` drives closed-loop
drivers -- the simulator's named profiles and random lane-keeping drivers
that are none of them (:func:`steer_model.datasets.random_driver`) -- with
the remnant at given shares of the torque variance
(:func:`steer_model.datasets.remnant_drive`), with and without ``1 - cos``
gusts, fits each drive with each method and records, per identifiable
quantity (``G*K_p``, ``G*K_c``, ``K_t``, ``T_I``, ``T_L``), the relative
error and whether the truth lies inside the estimate's 2-sigma interval.

The cases run in parallel processes (one numba thread each); every case is
seeded, so a run is reproducible.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import multiprocessing
import os
from typing import Any, Dict, Iterable, List, Mapping, Optional, Sequence, Tuple

import numpy as np

__all__ = [
    'QUANTITIES',
    'AccuracyCase',
    'noisy_drive',
    'NOISY_SIGNALS',
    'accuracy_cases',
    'run_case',
    'run_accuracy',
    'summarize',
    'plot_accuracy',
    'plot_remnant_spectrum',
    'cramer_rao_bound',
    'EFFICIENT_MEDIAN',
]

#: The identifiable quantities of the full model at constant speed.
QUANTITIES = ('G*K_p', 'G*K_c', 'K_t', 'T_I', 'T_L')


@dataclasses.dataclass(frozen=True)
class AccuracyCase:
    """One drive and one method.

    Attributes
    ----------
    driver : str
        A simulator profile name, or ``'random'`` (drawn from ``seed``).
    remnant_share : float
        Target ``var(remnant) / var(torque)``.
    gust_amplitude : float
        Largest wind gust [N] (0: calm).
    seed : int
    method : {'closed-loop', 'thesis'}
    duration : float
        Drive length [s].
    population, generations : int or None
        GA size (``None``: the method's default).
    remnant_bandwidth : float
        Cut-off of the remnant's low-pass [Hz]
        (:func:`steer_model.scenarios.remnant_torque`).
    basin_check : bool
        Closed-loop method: :attr:`FitSettings.basin_check`.
    settings : tuple of (str, value) pairs
        More :class:`FitSettings` fields to set (e.g. ``(('noise_order',
        32),)``): the Monte Carlo of a setting (``bench/accuracy_settings.py``).
    bound : bool
        Closed-loop method with remnant: also compute the drive's own
        Cramér-Rao bound (:func:`cramer_rao_bound`, ``'joint'``, with the
        fit's settings), so that each error can be judged against what the
        drive allows (``bench/efficiency.py``).
    sensor_noise : tuple of (str, float)
        ``(signal, standard deviation)`` pairs (SI; empty: noise-free): fit the
        drive as a car measures it, white noise of these levels on its signals,
        the speed too (:func:`noisy_drive`; ``bench/efficiency.py
        --sensor-noise`` passes the simulator's realistic levels,
        ``steer_sim.simulation.REALISTIC_NOISE``); the fit uses the thesis's
        signals only unless ``settings`` name ``sensors``.  The bound is then
        that of a fit that *knew the vehicle states* (the true near-point
        angle, curvature and wheel angle; the torque's sensor noise counted as
        remnant), the same for every setting of the observer.
    """

    driver: str
    remnant_share: float
    gust_amplitude: float
    seed: int
    method: str
    duration: float = 60.0
    population: Optional[int] = None
    generations: Optional[int] = None
    remnant_bandwidth: float = 2.0
    basin_check: bool = True
    settings: Tuple[Tuple[str, Any], ...] = ()
    bound: bool = False
    sensor_noise: Tuple[Tuple[str, float], ...] = ()


#: The signals :func:`noisy_drive` may put noise on.
NOISY_SIGNALS = ('curvature', 'lateral_error', 'torque', 'wheel_angle', 'speed', 'yaw_rate',
                 'heading_error', 'lateral_acceleration')


def noisy_drive(data, rng, noise: Mapping[str, float]):
    """Return ``(data as a car measures it, the torque's noise)``.

    White noise of standard deviation ``noise[name]`` (SI; e.g. the
    simulator's ``steer_sim.simulation.REALISTIC_NOISE`` as a dict) on every
    signal of :data:`NOISY_SIGNALS` the table has (as
    ``bench/accuracy_sensors.py``); a signal ``noise`` does not name is
    exact.  Raises ``ValueError`` for a name that is not a signal or a
    negative or non-finite level.
    """
    levels = dict(noise)
    unknown = sorted(set(levels) - set(NOISY_SIGNALS))
    if unknown:
        raise ValueError(f'no signal {", ".join(unknown)}: sensor noise is for '
                         f'{", ".join(NOISY_SIGNALS)}')
    for name, level in levels.items():
        if not (np.isfinite(level) and level >= 0):
            raise ValueError(f'{name} noise must be a finite standard deviation >= 0, '
                             f'got {level!r}')
    changes, torque_noise = {}, None
    for name in NOISY_SIGNALS:
        values = getattr(data, name, None)
        if values is None:
            continue
        noise = float(levels.get(name, 0.0)) * rng.standard_normal(len(values))
        changes[name] = np.asarray(values, dtype=float) + noise
        if name == 'torque':
            torque_noise = noise
    return data.replace(**changes), torque_noise


def _settings_key(settings) -> Tuple[Tuple[str, Any], ...]:
    """Hashable, ordered form of a case's ``settings`` (also from a JSON row's lists)."""
    return tuple(sorted((str(name), value) for name, value in (settings or ())))


def accuracy_cases(shares: Sequence[float] = (0.0, 0.05, 0.10, 0.20, 0.35),
                   gusts: Sequence[float] = (0.0, 1200.0), seeds: int = 20,
                   methods: Sequence[str] = ('closed-loop', 'thesis'),
                   drivers: Sequence[str] = ('smooth', 'tight', 'relaxed', 'stiff', 'random'),
                   duration: float = 60.0, population: Optional[int] = None,
                   generations: Optional[int] = None,
                   remnant_bandwidths: Sequence[float] = (2.0,),
                   basin_checks: Sequence[bool] = (True,),
                   settings: Sequence[Mapping[str, Any]] = ({},),
                   bound: bool = False,
                   sensor_noise: Optional[Mapping[str, float]] = None) -> List[AccuracyCase]:
    """Return the grid of cases: ``seeds`` drives per (share, gusts, bandwidth), drivers in turn.

    Every drive is fitted once per method and, for the closed-loop method,
    once per entry of ``basin_checks`` and of ``settings`` (mappings of more
    :class:`FitSettings` fields); ``bound``, ``sensor_noise``: those of
    :class:`AccuracyCase`.
    """
    cases = []
    for bandwidth in remnant_bandwidths:
        for share in shares:
            for gust in gusts:
                for seed in range(seeds):
                    driver = drivers[seed % len(drivers)]
                    for method in methods:
                        closed = method == 'closed-loop'
                        for check in basin_checks if closed else (True,):
                            for extra in settings if closed else ({},):
                                cases.append(AccuracyCase(
                                    driver, float(share), float(gust), seed, method, duration,
                                    population, generations, float(bandwidth), bool(check),
                                    _settings_key(dict(extra).items()), bool(bound),
                                    tuple(sorted(dict(sensor_noise or {}).items()))))
    return cases


def _quantities(parameters: dict, V_x: float) -> Dict[str, float]:
    from steer_model.parameters import identifiable_combinations
    values = dict(identifiable_combinations(parameters, V_x))
    values.update({'T_I': parameters['T_I'], 'T_L': parameters['T_L']})
    return values


def run_case(case: AccuracyCase) -> dict:
    """Drive and fit one case; never raises (failures become ``error``).

    Returns
    -------
    dict
        The case's fields, ``driver_values``, ``remnant_share_actual``,
        ``remnant_std`` [N m], and per quantity ``error`` (relative),
        ``z`` ((estimate - truth) / std, ``None`` without a std) and
        ``covered`` (``|z| <= 2``); with :attr:`AccuracyCase.bound` also
        ``bound`` (the drive's one-sigma Cramér-Rao bound, relative) and
        ``error_over_bound`` (``log(estimate / truth) / bound``: about
        standard normal for an efficient estimator; ``bound_error`` says
        why a bound could not be computed, the fit stays); ``vaf``,
        ``vaf_closed_loop``, ``std_inflation``, ``refusal``, ``wall_time``
        [s]; or ``error``.
    """
    import numba
    numba.set_num_threads(1)
    from steer_model.datasets import remnant_drive
    from steer_model.datasets import random_driver
    from steer_model.observer import DisturbancePrior
    from steer_model.profiles import get_driver

    from steer_estimator.estimation import FitSettings, fit

    row = dataclasses.asdict(case)
    try:
        rng = np.random.default_rng([case.seed, 17])
        driver = random_driver(rng) if case.driver == 'random' else get_driver(case.driver)
        noisy = bool(getattr(case, 'sensor_noise', ()))
        try:
            data, truth = remnant_drive(driver, case.remnant_share, case.gust_amplitude,
                                        duration=case.duration, seed=case.seed,
                                        remnant_bandwidth=case.remnant_bandwidth,
                                        sensors=noisy)
        except ValueError as error:
            if 'caps the remnant share' not in str(error):
                raise
            # this driver's reaction to its remnant caps the share: drive at the cap
            cap = float(str(error).rsplit('at most ', 1)[1].rstrip(')'))
            data, truth = remnant_drive(driver, 0.95 * cap, case.gust_amplitude,
                                        duration=case.duration, seed=case.seed,
                                        remnant_bandwidth=case.remnant_bandwidth,
                                        sensors=noisy)
        clean = torque_noise = None
        if noisy:
            clean = data
            if clean.speed is None:     # a car measures its speed too
                from steer_model.parameters import VehicleParameters
                clean = clean.replace(speed=np.full(len(clean), VehicleParameters().V_x))
            data, torque_noise = noisy_drive(clean, np.random.default_rng([case.seed, 19]),
                                             dict(case.sensor_noise))
        fields = dict(method=case.method, model='full', output='both',
                      population=case.population, generations=case.generations,
                      seed=case.seed, basin_check=case.basin_check,
                      initial_state='estimate' if case.method == 'thesis' else 'zero',
                      # remnant_drive's gusts act at the centre of gravity: no yaw moment
                      disturbances=DisturbancePrior(moment_std=0.0))
        if noisy:
            fields['sensors'] = ()      # the thesis's signals, unless the settings say
        fields.update(case.settings)
        settings = FitSettings(**fields)
        result = fit(data, settings, truth=driver.values)
        estimate = _quantities(result.parameters, settings.vehicle.V_x)
        true = _quantities(driver.values, settings.vehicle.V_x)
        std = {c['name']: c['std'] for c in result.combinations}
        std.update({n: result.std[n] for n in ('T_I', 'T_L')})
        quantities = {}
        for name in QUANTITIES:
            z = None if std[name] in (None, 0) else (estimate[name] - true[name]) / std[name]
            quantities[name] = {'estimate': estimate[name], 'truth': true[name],
                                'error': estimate[name] / true[name] - 1.0,
                                'std': std[name], 'z': z,
                                'covered': None if z is None else bool(abs(z) <= 2.0)}
        bound_error = None
        if case.bound and case.method == 'closed-loop' and case.remnant_share > 0:
            try:
                if noisy:
                    # the bound of a fit that knew the vehicle states (the same for every
                    # observer setting); the torque sensor's noise is remnant to it
                    near = clean.lateral_error / settings.vehicle.l_p \
                        + 2.0 * clean.heading_error
                    bound = cramer_rao_bound(
                        clean.replace(torque=data.torque, speed=None), truth, settings,
                        near_angle=near, remnant=truth.remnant + torque_noise)['joint']
                else:
                    bound = cramer_rao_bound(data, truth, settings)['joint']
            except (ValueError, np.linalg.LinAlgError) as error:
                # the fit stands; only its yardstick is missing
                bound, bound_error = {}, ' '.join(str(error).split())
            for name in QUANTITIES:
                entry = quantities[name]
                if bound.get(name):
                    entry['bound'] = bound[name]
                    entry['error_over_bound'] = (
                        float(np.log(entry['estimate'] / entry['truth'])) / bound[name])
        if bound_error is not None:
            row['bound_error'] = bound_error
        row.update({'driver_values': dict(driver.values),
                    'remnant_share_actual': truth.remnant_share,
                    'remnant_std': truth.remnant_std, 'quantities': quantities,
                    'vaf': result.vaf, 'vaf_closed_loop': result.vaf_closed_loop,
                    'std_inflation': result.std_inflation, 'refusal': result.refusal,
                    'wall_time': result.wall_time, 'error': None,
                    'observer_tuning': None if result.observer_tuning is None else {
                        k: result.observer_tuning[k]
                        for k in ('lateral_force_rate_std', 'lateral_error_std', 'selected',
                                  'yaw_moment_evidence') if k in result.observer_tuning}})
    except (ValueError, np.linalg.LinAlgError) as error:
        row['error'] = ' '.join(str(error).split())
    return row


def run_accuracy(cases: Iterable[AccuracyCase], jobs: Optional[int] = None,
                 progress: bool = True) -> List[dict]:
    """Run every case in ``jobs`` processes (default: the CPUs); rows in case order."""
    cases = list(cases)
    jobs = jobs or os.cpu_count() or 1
    context = multiprocessing.get_context('spawn')
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(cases), desc='accuracy cases', unit='fit')
    rows: List[Optional[dict]] = [None] * len(cases)
    with concurrent.futures.ProcessPoolExecutor(max_workers=jobs, mp_context=context) as pool:
        futures = {pool.submit(run_case, case): i for i, case in enumerate(cases)}
        for future in concurrent.futures.as_completed(futures):
            rows[futures[future]] = future.result()
            if bar is not None:
                bar.update(1)
    if bar is not None:
        bar.close()
    return rows


def summarize(rows: Sequence[dict]) -> List[dict]:
    """Per (method, share, gusts, bandwidth, basin check, settings): |error| and coverage.

    Returns
    -------
    list of dict
        ``method``, ``remnant_share``, ``gust_amplitude``,
        ``remnant_bandwidth``, ``basin_check``, ``settings`` (dict of the
        extra :class:`FitSettings` fields), ``cases``,
        ``failed``, ``refused`` (closed-loop fits the node would not publish),
        and per quantity ``mean_abs_error``, ``max_abs_error``, ``coverage``
        (share of cases whose 2-sigma interval holds the truth; ``None``
        without standard errors), ``median_relative_std`` (the stated
        uncertainty), and the same three of the fits that are not refused
        (``published_mean_abs_error``, ``published_max_abs_error``,
        ``published_coverage``).  Rows with bounds (:attr:`AccuracyCase.bound`)
        add, over the fitted cases: ``median_bound`` (the drives' one-sigma
        Cramér-Rao bound, relative), ``median_abs_error_over_bound``
        (:data:`EFFICIENT_MEDIAN`, 0.674, for an efficient estimator),
        ``within_2_bounds`` (0.95 for one), ``within_tolerance`` (share
        within 15 %), ``tolerance_reachable`` (share of drives whose bound
        makes 15 % two sigma or more: where any unbiased estimator is
        within 15 % in 95 % of repetitions), ``median_std_over_bound``
        (stated standard error over the bound), ``mean_error`` (signed,
        relative) and ``mean_error_over_bound`` (signed, with its standard
        error ``mean_error_over_bound_se``); the same of the published
        fits with the prefix ``published_``.
    """
    groups: Dict[tuple, List[dict]] = {}
    for row in rows:
        key = (row['method'], row['remnant_share'], row['gust_amplitude'],
               row.get('remnant_bandwidth', 2.0), row.get('basin_check', True),
               _settings_key(row.get('settings')))
        groups.setdefault(key, []).append(row)
    summary = []
    # (the settings' values may not compare with each other: sorted by their repr)
    for (method, share, gust, bandwidth, check, extra), members in sorted(
            groups.items(), key=lambda item: item[0][:5] + (repr(item[0][5]),)):
        fitted = [m for m in members if m.get('error') is None]
        entry = {'method': method, 'remnant_share': share, 'gust_amplitude': gust,
                 'remnant_bandwidth': bandwidth, 'basin_check': check, 'settings': dict(extra),
                 'cases': len(members), 'failed': len(members) - len(fitted),
                 'refused': sum(1 for m in fitted if m.get('refusal'))}
        published = [m for m in fitted if not m.get('refusal')]
        for name in QUANTITIES:
            entry[name] = {}
            for prefix, group in (('', fitted), ('published_', published)):
                errors = np.array([abs(m['quantities'][name]['error']) for m in group])
                covered = [m['quantities'][name]['covered'] for m in group
                           if m['quantities'][name]['covered'] is not None]
                entry[name].update({
                    f'{prefix}mean_abs_error': float(errors.mean()) if errors.size else None,
                    f'{prefix}max_abs_error': float(errors.max()) if errors.size else None,
                    f'{prefix}coverage': float(np.mean(covered)) if covered else None})
            relative = [m['quantities'][name]['std'] / abs(m['quantities'][name]['estimate'])
                        for m in fitted if m['quantities'][name]['std']]
            entry[name]['median_relative_std'] = float(np.median(relative)) if relative \
                else None
            for prefix, group in (('', fitted), ('published_', published)):
                bounded = [m['quantities'][name] for m in group
                           if m['quantities'][name].get('bound')]
                if bounded:
                    entry[name].update({prefix + key: value
                                        for key, value in _bound_summary(bounded).items()})
        summary.append(entry)
    return summary


#: Median of ``|x|`` for a standard normal ``x``: ``median_abs_error_over_bound`` of
#: an efficient, unbiased estimator.
EFFICIENT_MEDIAN = 0.6744897501960817


def _bound_summary(quantities: Sequence[dict], tolerance: float = 0.15) -> dict:
    """Errors of one quantity against each drive's own Cramér-Rao bound."""
    bound = np.array([q['bound'] for q in quantities])
    ratio = np.abs([q['error_over_bound'] for q in quantities])
    stated = np.array([q['std'] / abs(q['estimate']) if q['std'] else np.nan
                       for q in quantities]) / bound
    error = np.abs([q['estimate'] / q['truth'] - 1.0 for q in quantities])
    signed = np.array([q['error_over_bound'] for q in quantities])
    return {
        'mean_error': float(np.mean([q['estimate'] / q['truth'] - 1.0 for q in quantities])),
        'mean_error_over_bound': float(np.mean(signed)),
        'mean_error_over_bound_se': (float(np.std(signed, ddof=1) / np.sqrt(signed.size))
                                     if signed.size > 1 else None),
        'median_bound': float(np.median(bound)),
        'median_abs_error_over_bound': float(np.median(ratio)),
        'within_2_bounds': float(np.mean(ratio <= 2.0)),
        'within_tolerance': float(np.mean(error <= tolerance)),
        'tolerance_reachable': float(np.mean(2.0 * bound <= np.log1p(tolerance))),
        'median_std_over_bound': (float(np.nanmedian(stated)) if np.isfinite(stated).any()
                                  else None)}


def plot_accuracy(path: str, rows: Sequence[dict]) -> None:
    """PNG: |relative error| of every quantity against the remnant share.

    One panel per quantity; each method a colour, calm (circles) and gusts
    (triangles) drives, the median as a line.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fitted = [r for r in rows if r.get('error') is None]
    methods = sorted({r['method'] for r in fitted})
    colours = {'closed-loop': 'tab:blue', 'thesis': 'tab:red'}
    fig, axes = plt.subplots(1, len(QUANTITIES), figsize=(4.0 * len(QUANTITIES), 3.8),
                             sharey=True)
    for ax, name in zip(axes, QUANTITIES):
        for method in methods:
            for gust, marker in ((0.0, 'o'), (1.0, '^')):
                points = [(r['remnant_share'], abs(r['quantities'][name]['error']) * 100)
                          for r in fitted if r['method'] == method
                          and (r['gust_amplitude'] > 0) == bool(gust)]
                if not points:
                    continue
                x, y = np.array(points).T
                jitter = (0.004 if method == 'thesis' else -0.004) + (0.002 if gust else 0)
                ax.scatter(100 * (x + jitter), y, s=9, marker=marker, alpha=0.45,
                           color=colours.get(method, 'k'),
                           label=f'{method}, {"gusts" if gust else "calm"}')
            shares = sorted({r['remnant_share'] for r in fitted if r['method'] == method})
            medians = [np.median([abs(r['quantities'][name]['error']) * 100 for r in fitted
                                  if r['method'] == method and r['remnant_share'] == share])
                       for share in shares]
            ax.plot(100 * np.array(shares), medians, color=colours.get(method, 'k'), lw=1.5)
        ax.set_xlabel('remnant [% of torque variance]')
    _finish_error_figure(fig, axes, path, legend_columns=4)


def plot_remnant_spectrum(path: str, rows: Sequence[dict]) -> None:
    """PNG: |relative error| of every quantity against the remnant's low-pass cut-off.

    Closed-loop fits the estimator would publish, with the basin check (the
    default) and without it; the median as a line.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fitted = [r for r in rows if r.get('error') is None and not r.get('refusal')]
    fig, axes = plt.subplots(1, len(QUANTITIES), figsize=(4.0 * len(QUANTITIES), 3.8),
                             sharey=True)
    styles = ((True, 'tab:blue', 'basin check (default)', -0.03),
              (False, 'tab:gray', 'no basin check', 0.03))
    cut_offs = sorted({r['remnant_bandwidth'] for r in fitted})
    for ax, name in zip(axes, QUANTITIES):
        for check, colour, label, jitter in styles:
            group = [r for r in fitted if bool(r.get('basin_check', True)) == check]
            if not group:
                continue
            x = np.array([r['remnant_bandwidth'] for r in group])
            y = np.array([abs(r['quantities'][name]['error']) * 100 for r in group])
            ax.scatter(x * np.exp(jitter), np.maximum(y, 1e-3), s=9, alpha=0.45,
                       color=colour, label=label)
            bands = sorted(set(x.tolist()))
            ax.plot(bands, [np.median(y[x == b]) for b in bands], color=colour, lw=1.5)
        ax.set_xscale('log')
        ax.set_xticks(cut_offs)
        ax.set_xticklabels([f'{b:g}' for b in cut_offs])
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel('remnant low-pass cut-off [Hz]')
    _finish_error_figure(fig, axes, path, legend_columns=2)


def _finish_error_figure(fig, axes, path: str, legend_columns: int) -> None:
    """Log |error| axes titled by :data:`QUANTITIES`, one legend on top; save and close."""
    import matplotlib.pyplot as plt

    for ax, name in zip(axes, QUANTITIES):
        ax.set_yscale('log')
        ax.set_title(name)
        ax.grid(True, which='both', alpha=0.3)
    axes[0].set_ylabel('|relative error| [%]')
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc='upper center', ncol=legend_columns, fontsize=8)
    fig.tight_layout(rect=(0, 0, 1, 0.9))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def cramer_rao_bound(data, truth, settings=None,
                     noise_order: Optional[int] = None, *, near_angle=None,
                     remnant=None) -> Dict[str, dict]:
    """Cramér-Rao bound of the closed-loop method's parameters on a simulated drive.

    The information of the prediction-error criterion (Gaussian innovations)
    at the *true* driver parameters, with the noise model an AR model fitted
    to the *true* remnant (known only in simulation): ``J^T J / s**2`` with
    ``J`` the Jacobian of the whitened innovations
    (:meth:`steer_estimator.closed_loop.DriverWindow.evaluate`, nuisance
    coefficients projected out) and ``s**2`` their variance.  The vehicle
    states come from the observer as in a fit.

    Parameters
    ----------
    data : SignalTable
        The drive (:func:`steer_model.datasets.remnant_drive`).
    truth : DriveTruth
        Its driver and remnant.
    settings : FitSettings, optional
        Model, vehicle, observer and burn-in (default: the defaults).
    noise_order : int, optional
        Order of the AR model of the remnant (default: the settings').
    near_angle : array_like, shape (N,), optional
        The true near-point angle [rad] (``e / l_p + 2 psi_L`` of the
        noise-free drive): the bound of a fit that knew the vehicle states.
        Default: the observer's estimate from ``data``, as in a fit (its
        prior tuned when ``settings.observer_tuning`` says so).
    remnant : array_like, shape (N,), optional
        What the driver model does not explain [N m], if more than
        ``truth.remnant`` (e.g. plus the torque sensor's noise).

    Returns
    -------
    dict
        ``'joint'``: one-sigma relative bound [-] of each log-parameter
        (:attr:`DriverWindow.search_names`: ``G*K_p``, ``G*K_c``, ``K_t``,
        ``T_I``, ``T_L``, ``tau_p`` for the full model) with the AR
        coefficients estimated too -- what an estimator that does not know the
        remnant's spectrum can reach; ``'noise_known'``: the same with the
        spectrum known (never larger: a Schur complement).  In closed loop the
        driver's inputs carry the past remnant, so the two differ.
    """
    from steer_model.observer import ObserverSettings, VehicleObserver

    from steer_estimator.closed_loop import DriverWindow, NoiseModel
    from steer_estimator.estimation import FitSettings

    if not np.any(truth.remnant):
        raise ValueError('the drive has no remnant: the bound is zero')
    settings = settings or FitSettings()
    speed = getattr(data, 'speed', None)
    if near_angle is None:
        observer = settings.observer or ObserverSettings()
        if settings.observer_tuning != 'none':
            # as in a fit: the observer chosen by the filter's likelihood
            from steer_estimator.closed_loop import tuned_observer_settings
            observer, _ = tuned_observer_settings(settings, data.dt, data.wheel_angle,
                                                  data.curvature, data.lateral_error, speed)
        near_angle = VehicleObserver(settings.vehicle, data.dt, observer).smooth(
            data.wheel_angle, data.curvature, data.lateral_error, speed).near_angle
    window = DriverWindow(data.curvature, np.asarray(near_angle, dtype=float), data.wheel_angle,
                          data.torque, data.dt, settings.model, settings.vehicle,
                          burn_in=settings.burn_in, speed=speed)
    z = window.search_vector(truth.driver.values)     # (reads the model's own names)
    order = settings.noise_order if noise_order is None else noise_order
    remnant = truth.remnant if remnant is None else np.asarray(remnant, dtype=float)
    noise = NoiseModel.fit(remnant[window.skip:], order)
    evaluation = window.evaluate(z, noise.coefficients, jacobian=True,
                                 step=settings.covariance_step)
    if evaluation.jacobian is None:
        raise ValueError('the driver model is not finite at the true parameters')
    information = evaluation.jacobian.T @ evaluation.jacobian / np.var(evaluation.innovations)
    n = len(window.search_names)
    joint = np.sqrt(np.diag(np.linalg.inv(information))[:n])
    known = np.sqrt(np.diag(np.linalg.inv(information[:n, :n])))
    return {'joint': dict(zip(window.search_names, joint.tolist())),
            'noise_known': dict(zip(window.search_names, known.tolist()))}
