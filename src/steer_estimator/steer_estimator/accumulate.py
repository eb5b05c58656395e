"""Pool one driver's window fits into a profile that converges, and detect a driver change.

No ROS here: :class:`Accumulator` takes the engine's window fits
(:class:`~steer_estimator.estimation.FitResult`) one hop after another --
the online estimator's (:mod:`steer_estimator.online`) or ``steer-track``'s
-- and keeps the pooled profile of the current driver.

Coordinates.  The engine states a fit's covariance for ``log(theta)`` (its
Levenberg-Marquardt works in log-parameters; :mod:`steer_estimator.identifiability`).
The accumulator works in the logs of the *identifiable quantities*
(:func:`quantity_names`: full model ``G*K_p``, ``G*K_c``, ``K_t``, ``T_I``,
``T_L``, ``tau_p``; simplified model its five parameters), except the delay
``tau_p``, which is pooled as a value in seconds
(:attr:`AccumulatorConfig.linear`: the data bound it absolutely, to some
tens of ms, and its estimates reach the engine's floor; as a log its
information would grow with the estimate and favour long delays).  Their
covariance is the parameters' projected by the combinations' gradients
(:func:`~steer_estimator.identifiability.combination_gradients`), which are
orthogonal to the full model's unresolved direction.  The engine widens some
standard errors after the covariance is formed (a relative floor, the
profile likelihood of its basin check, engine step 7); the window's
covariance keeps the projected *correlations* and takes the *stated*
standard errors (:func:`window_information`), so a window counts with
exactly the uncertainty it reports.

Pooling (information form).  Window ``k`` gives ``phi_k`` (the coordinates) and
``C_k``; its information is ``I_k = C_k^-1`` (zero in the quantities it
has no standard error for).  The pool keeps ``I = sum w_k I_k``, ``h = sum
w_k I_k phi_k`` and ``q = sum w_k phi_k' I_k phi_k``: the estimate is
``phi = I^-1 h`` -- the information-weighted mean, the maximum-likelihood
combination of independent windows of an unchanged driver -- and its
covariance ``I^-1``.  Memory and cost per hop are those of a 6 x 6 matrix,
whatever the length of the drive.

* Only windows that do not overlap the last pooled one are pooled (a window
  must start after the last pooled window ended), so no sample is counted
  twice: with ``hop_s < window_s`` one window in ``window_s / hop_s`` is
  pooled, the others are only tested.
* Forgetting (:attr:`AccumulatorConfig.forgetting_s`, default off):
  information of age ``a`` [s] (from its window's end to the newest
  window's end) weighs ``w = exp(-a / forgetting_s)``, for a profile that
  drifts slowly.  ``I^-1`` is then conservative for a driver that does not
  drift (the true variance is ``I^-1 (sum w^2 I_k) I^-1 <= I^-1``).
* Scatter (:attr:`AccumulatorConfig.scale_by_scatter`, default on): the
  windows' scatter about the pool, ``Q = q - h' I^-1 h``, is chi-square with
  ``sum rank(I_k) - rank(I)`` degrees of freedom if the windows' covariances
  are right; where ``R^2 = Q / dof`` exceeds 1 (the windows scatter more than
  they say) the pooled covariance is multiplied by ``R^2`` (Birge's ratio,
  as ``steer-fleet``'s pooled drives).
* Refused windows (:attr:`AccumulatorConfig.pool_refused`, default on): a
  window refused *only* because it does not determine some quantity (the
  engine's ``'the window does not determine the driver'``: e.g. T_I known to
  40 %) still determines the others, and its large standard errors give
  the poorly determined ones little weight: it is pooled.  Windows refused
  for anything else -- too low a VAF (a window across a driver switch, a
  fit that explains nothing), not closed-loop stable, innovations far from
  white -- are not.

Blocks (:attr:`AccumulatorConfig.block_s`).  A 30 s window's estimate and
its covariance are the Gaussian approximation of its likelihood at the
estimate, and where a quantity is weakly determined the curvature depends on
where the estimate landed: a window whose T_I reaches ~0 states a small
error in seconds, a window at high gains a small relative one.  Weights
``I_k`` correlated with ``phi_k`` bias the information-weighted mean
(measured on simulated drives: 99 % of a driver's T_I weight on its three
lowest of ten windows, the pool at T_I -51 % where the windows' plain mean
was -4 % and the fit of all 300 s +14 %; package README).  With blocks the
pooled windows of a stint that follow each other without a gap are grouped
into blocks of up to ``block_s`` seconds of data, and the caller fits each
block's data as one window whenever a window joins it
(:meth:`Accumulator.block_due`, :meth:`Accumulator.add_block`; the online
core does, :class:`~steer_estimator.online.OnlineEstimator`): the block
then counts with that fit -- the likelihood of all its samples -- instead
of its windows' estimates (windows pooled after the block's last fit count
beside it until the next).  Closed blocks do not overlap, so the information
form above pools them as it pools windows, with the cost of one fit of at
most ``block_s`` per pooled window and memory of ``block_s`` of samples.
Once a closed block is in the pool, a new block is held back (not in the
profile) until it holds half of ``block_s`` of data: a short block's
estimate beside a long block's fit is again weighted by where it landed.
A block whose fit may not be pooled keeps its windows' estimates.

Change detection.  Each new window with an estimate (also a refused one,
as long as its fit is stable and has a covariance) is compared with the
pool of the stint's windows before it is pooled (with blocks too: the
information-weighted mean of the pooled windows' own fits, not the block
fits the profile counts -- a 30 s window and a 240 s fit of one driver
differ by the short window's bias, which cancels only between windows of
one length; measured: two false changes in 80 minutes of one driver when
windows were tested against the block pool), over the quantities the window determines
(:meth:`~steer_estimator.estimation.FitResult.determined`) and the pool
has, ``d = phi_w - phi``, ``S = R^2 (C_w + I^-1)`` (``R^2 >= 1`` the pool's
scatter ratio), ``chi2 = d' S^-1 d`` with ``dof = len(d)``.  Under an
unchanged driver with honest standard errors ``chi2`` is chi-square with
``dof`` degrees of freedom, so ``chi2 > chi2.ppf(1 - alpha, dof)`` has
probability ``alpha`` (:attr:`AccumulatorConfig.alpha`) per test; a window
that overlaps pooled data is correlated with the pool, which only makes
the test conservative (``C_w + I^-1`` overstates ``var(d)``).  A change is
announced after :attr:`AccumulatorConfig.consecutive` consecutive
exceedances (which can only lower the false-alarm rate below ``alpha`` per
hop), or at once by one window whose p-value is below
:attr:`AccumulatorConfig.strong_alpha` (1e-8: a window that differs that
much is the new driver, and waiting for a second costs a hop; the windows'
tails are heavier than chi-square -- measured on 3,147 tests of one
driver, p < 1e-3 in 0.57 % of them, p < 1e-6 in 3, p < 1e-8 in 1 -- so
the per-hop rates are those measured, not the nominal ones).  An exceeding window is never pooled.

The windows' own pool's scatter ratio ``R^2`` scales the test by how much
the windows scatter beyond what they state.  (A calibration by the median
of the stint's test statistics was tried and removed: in a young stint a
change's first exceedances soon made half of its history, and the demo's
switch was never announced; bench/README.md.)

The score test (:attr:`AccumulatorConfig.change_test` ``'score'``; the online
core's default, :attr:`~steer_estimator.online.OnlineConfig.change_test`). Instead of
the new window's fit, the closed-loop method's residual of its newest
:attr:`AccumulatorConfig.score_tail_s` of data is evaluated *at the pool*
(:meth:`Accumulator.score_point`: the windows' pool; the nuisance re-solved,
the residual whitened by the pool's noise model -- the AR polynomial of the
last pooled window's residual at that point, kept by the caller), with its
gradient ``g`` and information ``I`` in the log-quantities
(:func:`~steer_estimator.closed_loop.score_at`); the one-step estimate
``I^-1 g`` is tested against ``c I^-1 + C_pool`` over every quantity the pool
informs (:func:`score_statistic`), and one p-value below
:attr:`AccumulatorConfig.score_alpha` (1e-4) announces a change. Nothing is
fitted, so the fits' heavy tails (an estimate landing somewhere odd) do not
enter, and the 20 s tail holds only the new driver 20 s after a switch.

Calibration.  Taken at its word (``c = 1``) the score's information is
optimistic -- the pool's noise model is another window's, and the pool's
point an estimate: over 1,502 tests of one driver the median p-value was
0.29 and 3.3 % were below 1e-3.  :attr:`AccumulatorConfig.score_inflation`
``c = 1.5`` puts that median at 0.50 (flat in the pool's size from 120 s
on), 2.5 % below 1e-2 and none below 1e-3, so ``score_alpha`` is about the
per-test false-alarm probability (conservatively in the far tail).  A
young pool (less than :attr:`AccumulatorConfig.score_min_pool_s`, 60 s, of
pooled windows: after the first window, after a change) is tested by the
window rule instead: a pool of one or two short, weakly determined windows
is where the score met data its point was not made from with too little
to go on (a false change on a pool of two 20 s windows; bench/README.md,
"score_test.py", "The score test calibrated").  Re-fitting the AR
polynomial to the new residual instead gives a well-calibrated but
powerless test: another driver's misfit is whitened away.  While the
score test speaks, a window refused for its VAF is not counted as
unexplained.

A change restarts the pool:
the new driver's stint is taken to begin at the end of the last window that
passed the test (the switch came after it, or near its end), and only
windows that start after that are pooled for the new driver; until the
first one, there is no accumulated profile.

Units: times in seconds of the samples' clock; quantities SI (gains
N m/rad, times s); the covariances are of natural logs (relative errors).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Dict, Optional, Tuple

import numpy as np
from steer_model.parameters import COMBINATION_NAMES, FULL_PARAMETER_NAMES

from .identifiability import combination_gradients

__all__ = [
    'NOT_DETERMINED_PREFIX',
    'quantity_names',
    'WindowInformation',
    'window_information',
    'AccumulatorConfig',
    'AccumulatedProfile',
    'HopUpdate',
    'Accumulator',
    'CHANGE_TESTS',
    'score_statistic',
]

#: Values of :attr:`AccumulatorConfig.change_test`.
CHANGE_TESTS = ('window', 'score')

#: How the engine's refusal of a window that does not determine the driver begins
#: (:func:`steer_estimator.estimation._closed_loop_refusal`); such windows may be pooled.
NOT_DETERMINED_PREFIX = 'the window does not determine the driver'

#: A pooled window continues the current block when it starts at most this fraction of its
#: length after the block's end (the next non-overlapping window on the hop grid starts one
#: sample after it); a block is closed when another window would take it this fraction
#: beyond ``block_s``.
_BLOCK_GAP = 0.01

_FULL_QUANTITIES = COMBINATION_NAMES + ('T_I', 'T_L', 'tau_p')
_SIMPLIFIED_QUANTITIES = ('K_p', 'K_c', 'T_I', 'T_L', 'tau_p')


def quantity_names(model: str) -> Tuple[str, ...]:
    """Return the identifiable quantities the accumulator pools for a model.

    Parameters
    ----------
    model : {'full', 'simplified'}

    Returns
    -------
    tuple of str
        Full model: ``('G*K_p', 'G*K_c', 'K_t', 'T_I', 'T_L', 'tau_p')``
        (gains N m/rad at the window's reference speed, times s);
        simplified: ``('K_p', 'K_c', 'T_I', 'T_L', 'tau_p')``.
    """
    if model == 'full':
        return _FULL_QUANTITIES
    if model == 'simplified':
        return _SIMPLIFIED_QUANTITIES
    raise ValueError(f'unknown model {model!r}: expected full or simplified')


@dataclasses.dataclass(frozen=True)
class WindowInformation:
    """One window's estimate in the accumulator's coordinates.

    Attributes
    ----------
    names : tuple of str
        :func:`quantity_names` of the model.
    coordinates : ndarray, shape (n,)
        The quantities in the pool's coordinates: natural logs (SI units
        inside the log), or the values themselves where :attr:`linear`.
    covariance : ndarray, shape (n, n)
        Covariance of ``coordinates``; rows and columns of quantities without
        a standard error are 0 and :attr:`informed` is false there.
    linear : ndarray of bool, shape (n,)
        Quantities pooled as they are (``tau_p``), not as logs.
    informed : ndarray of bool, shape (n,)
        Quantities with a finite, positive standard error.
    determined : ndarray of bool, shape (n,)
        Quantities the window determines (relative standard error at most
        the engine's ``max_relative_std``).
    start_s, end_s : float
        Stamps of the window's first and last sample [s].
    """

    names: Tuple[str, ...]
    coordinates: np.ndarray
    covariance: np.ndarray
    linear: np.ndarray
    informed: np.ndarray
    determined: np.ndarray
    start_s: float
    end_s: float

    @property
    def duration(self) -> float:
        """Window length [s] (last minus first stamp)."""
        return self.end_s - self.start_s

    def information(self) -> np.ndarray:
        """Return the information matrix ``C^-1`` (zero outside :attr:`informed`)."""
        n = len(self.names)
        info = np.zeros((n, n))
        idx = np.flatnonzero(self.informed)
        if idx.size:
            info[np.ix_(idx, idx)] = np.linalg.inv(self.covariance[np.ix_(idx, idx)])
        return info


def _stated(result) -> Dict[str, Tuple[float, Optional[float]]]:
    """Return the fit's quantities as name -> (value, stated standard error or None)."""
    out = {}
    for combination in result.combinations:
        out[combination['name']] = (float(combination['value']), combination['std'])
    for name in result.parameter_names:
        if name not in out:
            out[name] = (float(result.parameters[name]), result.std.get(name))
    return out


def window_information(result, start_s: float, end_s: float, max_relative_std: float = 0.3,
                       linear: Tuple[str, ...] = ('T_I', 'T_L', 'tau_p'),
                       ) -> Optional[WindowInformation]:
    """Express a window fit in the accumulator's coordinates (module docstring).

    Parameters
    ----------
    result : FitResult
        A fit of the window (full or simplified model).
    start_s, end_s : float
        Stamps of the window's first and last sample [s].
    max_relative_std : float
        Relative one-sigma error up to which a quantity counts as
        determined (the engine's ``FitSettings.max_relative_std``).
    linear : tuple of str
        Quantities pooled as values, not logs (:attr:`AccumulatorConfig.linear`).

    Returns
    -------
    WindowInformation or None
        ``None`` when the fit gives no usable standard error at all.
    """
    names = quantity_names(result.model)
    stated = _stated(result)
    n = len(names)
    parameter_names = tuple(result.parameter_names)
    log_cov = np.asarray(result.uncertainty.log_covariance, dtype=float)
    # rows: d log(quantity) / d log(theta)
    rows = np.zeros((n, len(parameter_names)))
    if result.model == 'full':
        if parameter_names != FULL_PARAMETER_NAMES:
            raise ValueError(f'unexpected parameter order {parameter_names}')
        speed = result.reference_speed
        if speed is None:
            raise ValueError('a full-model fit without a reference speed')
        gradients = combination_gradients(dict(result.parameters), float(speed))
    else:
        gradients = {}
    for i, name in enumerate(names):
        if name in gradients:
            rows[i] = gradients[name]
        else:
            rows[i, parameter_names.index(name)] = 1.0
    values = np.array([stated[name][0] for name in names], dtype=float)
    relative = np.full(n, np.nan)
    for i, name in enumerate(names):
        std = stated[name][1]
        if std is not None and values[i] > 0 and math.isfinite(std) and std > 0:
            relative[i] = float(std) / values[i]
    with np.errstate(invalid='ignore'):
        projected = rows @ np.where(np.isfinite(log_cov), log_cov, 0.0) @ rows.T
    scale = np.sqrt(np.clip(np.diag(projected), 0.0, None))
    informed = np.isfinite(relative) & (scale > 0) & (values > 0)
    if not informed.any():
        return None
    idx = np.flatnonzero(informed)
    # Stated errors beyond the projected ones (the engine's floor, the profile
    # likelihood's widening, which it adds after forming the covariance) are taken as
    # independent error: added to the diagonal, so a widened quantity keeps its
    # covariances and loses correlation.  A stated error below the projected one
    # scales its row and column.
    sub = projected[np.ix_(idx, idx)]
    sub = 0.5 * (sub + sub.T)
    factor = np.minimum(1.0, relative[idx] / scale[idx])
    sub = sub * np.outer(factor, factor)
    sub[np.diag_indices_from(sub)] = relative[idx] ** 2
    is_linear = np.array([name in linear for name in names])
    # the coordinates: a log's error is relative, a value's absolute
    unit = np.where(is_linear, values, 1.0)[idx]
    block = sub * np.outer(unit, unit)
    covariance = np.zeros((n, n))
    # a matrix that lost definiteness is pulled towards its diagonal until it is positive
    full, diagonal = block, np.diag(np.diag(block))
    shrink = 1.0
    while np.linalg.eigvalsh(block).min() <= 1e-12 * np.max(np.diag(block)) and shrink > 0:
        shrink = max(shrink - 0.1, 0.0)
        block = shrink * full + (1.0 - shrink) * diagonal
    covariance[np.ix_(idx, idx)] = block
    determined = informed & (relative <= max_relative_std)
    logs = np.where(values > 0, np.log(np.where(values > 0, values, 1.0)), np.nan)
    coordinates = np.where(is_linear, values, logs)
    return WindowInformation(names, coordinates, covariance, is_linear, informed, determined,
                             float(start_s), float(end_s))


def score_statistic(score, values: Dict[str, float], covariance: np.ndarray,
                    linear: Tuple[str, ...] = ('T_I', 'T_L', 'tau_p'),
                    max_relative_std: Optional[float] = None,
                    inflation: float = 1.0) -> Tuple[float, int]:
    """Return the score test of new data against a pool, and its degrees of freedom.

    ``score`` (:class:`~steer_estimator.closed_loop.PoolScore`) is the score
    ``g`` and information ``I`` of the new data in the log-quantities at the
    pool's ``values``.  The one-step estimate ``delta = I^-1 g`` (Rao's score
    test as a Wald form: the distance of the new data's likelihood optimum
    from the pool, to first order, without fitting it) is expressed in the
    pool's coordinates (``linear`` quantities as values) and tested against
    ``I^-1 + C_pool`` over the quantities the pool informs (and, with
    ``max_relative_std``, the new data's information determines to that):
    ``delta' (c I^-1 + C_pool)^-1 delta``, chi-square with that many degrees
    of freedom when the pool's driver drove the new data and ``c I^-1`` is
    the one-step estimate's covariance.  With ``c = 1`` (the information
    taken at its word) one driver's statistics are about 1.5 times too large
    -- the noise model is another window's and the point an estimate --
    hence ``inflation`` (bench/README.md, "The score test calibrated").

    Parameters
    ----------
    score : PoolScore
    values : dict
        The pool's quantities (SI) by :attr:`PoolScore.names`.
    covariance : ndarray, shape (n, n)
        The pool's covariance in its coordinates (:func:`quantity_names`
        order, zero rows where uninformed).
    linear : tuple of str
    max_relative_std : float, optional
        Test only the quantities the new data determine to this relative
        one-sigma error (``None``: every quantity the pool informs -- what
        :class:`Accumulator` does; measured the more powerful).
    inflation : float
        ``c`` [-], the factor on the new data's own covariance ``I^-1``
        (:attr:`AccumulatorConfig.score_inflation`; 1: none).

    Returns
    -------
    (float, int)
        ``(nan, 0)`` when no quantity is tested.
    """
    names = tuple(score.names)
    value = np.array([float(values[n]) for n in names])
    information = np.asarray(score.information, dtype=float)
    inverse = np.linalg.pinv(0.5 * (information + information.T), rcond=1e-10, hermitian=True)
    unit = np.array([v if n in linear else 1.0 for n, v in zip(names, value)])
    delta = unit * (inverse @ np.asarray(score.score, dtype=float))
    own = inverse * np.outer(unit, unit)
    pool = np.asarray(covariance, dtype=float)
    relative = np.sqrt(np.clip(np.diag(own), 0.0, None)) / np.abs(unit)
    use = (np.diag(pool) > 0) & np.isfinite(delta)
    if max_relative_std is not None:
        use &= relative <= max_relative_std
    idx = np.flatnonzero(use)
    if not idx.size:
        return math.nan, 0
    S = float(inflation) * own[np.ix_(idx, idx)] + pool[np.ix_(idx, idx)]
    return float(delta[idx] @ np.linalg.solve(S, delta[idx])), int(idx.size)


def _chi2_threshold_and_p(statistic: float, dof: int, alpha: float) -> Tuple[float, float]:
    """Return the chi-square test's threshold at ``alpha`` and the statistic's p-value."""
    import scipy.stats

    return (float(scipy.stats.chi2.ppf(1.0 - alpha, dof)),
            float(scipy.stats.chi2.sf(statistic, dof)))


@dataclasses.dataclass(frozen=True)
class AccumulatorConfig:
    """Settings of an :class:`Accumulator`.

    Attributes
    ----------
    forgetting_s : float
        Time constant [s] of the exponential forgetting of old information;
        0 or ``inf``: none (the default: everything since the driver took
        the wheel counts).
    alpha : float
        False-alarm probability of one change test (0 < alpha < 1).
    consecutive : int
        Consecutive exceedances that announce a change (at least 1).
    pool_refused : bool
        Pool windows refused only for not determining the driver.
    scale_by_scatter : bool
        Multiply the pooled covariance by the windows' scatter ratio where
        it exceeds 1 (and the change test's covariance by the same).
    max_relative_std : float
        Relative one-sigma error up to which a window determines a quantity
        (the change test uses only those).
    min_windows_for_test : int
        Pooled windows needed before windows are tested against the pool.
    count_unexplained : bool
        A window the online estimator rejected for anything but not
        determining the driver (a VAF below ``min_vaf``, a fitted driver that
        does not keep the lane, innovations far from white) counts as an
        exceedance, whatever its chi-square: the pooled driver does not
        explain it (the windows across a switch are such windows).  Its
        false alarms are those refusals' rate under one driver (measured,
        see the package README).
    linear : tuple of str
        Quantities pooled as values rather than logs: the delay ``tau_p``,
        whose estimates reach the engine's floor (1e-6 s and below) where the
        data allow any short delay -- its log then scatters by several units
        and, through its correlation with T_I and T_L, an average of logs
        drags those too (measured: T_I +16 % off after 5 minutes where the
        windows averaged +4 %).  Its stated standard error is in seconds
        (the profile likelihood's range), which the value's scale fits.
        T_I and T_L likewise: a window whose T_I reaches ~0 determines
        ``T_L - T_I``, a straight line in values and a curve in logs.
    systematic : float
        Relative one-sigma error added (in quadrature) to every pooled
        quantity's: what is common to all windows of a driver -- the
        engine's bias for that driver -- does not average out (measured on
        simulated drives: T_I, T_L 10 % off for one driver in all of its 30 s
        windows; package README).  It does not enter the change test (a
        common error cancels in a window's difference from the pool).
    strong_alpha : float
        A single window whose test's p-value is below this (and below
        ``alpha ** 2``, :attr:`strong`) announces a change at once (0: never --
        always :attr:`consecutive` exceedances).
    block_s : float
        Blocks (module docstring, "Blocks"): the pooled windows of a stint
        that follow each other without a gap form blocks of up to this many
        seconds of data, and a block of two windows or more counts with the
        fit of all its data as one window (:meth:`Accumulator.add_block`,
        made by the caller) instead of its windows' estimates; 0: off
        (every window counts with its own fit).
    change_test : {'window', 'score'}
        What a new window is tested with (module docstring, "Change
        detection"): ``'window'`` its fit against the windows' pool (the
        default here: the score needs a caller that computes it);
        ``'score'`` the score of its newest :attr:`score_tail_s`
        of data at the windows' pool, no fit (:func:`score_statistic`; the
        caller computes the score, :meth:`Accumulator.score_point`,
        :func:`steer_estimator.estimation.pool_score`).  With ``'score'``
        the test uses :attr:`score_alpha` and :attr:`score_consecutive`
        instead of ``alpha`` and ``consecutive``, and a window the online
        estimator refused is not counted as unexplained
        (:attr:`count_unexplained`): the score test is that judgement.
    score_tail_s : float
        Seconds of the newest data the score is taken over (0: the whole window).
    score_alpha : float
        False-alarm probability of one score test (with
        :attr:`score_inflation` calibrated: measured at or below it).
    score_consecutive : int
        Consecutive score exceedances that announce a change.
    score_inflation : float
        Factor [-] on the new data's own covariance ``I^-1`` in the score
        test (:func:`score_statistic`): the score's information is
        optimistic (the new data are whitened by another window's noise
        model, at a point that is itself an estimate).  1.5, measured: it
        puts the median p-value of one driver's 1,502 score tests at 0.50
        (at 1: 0.29, p < 1e-3 in 3.3 % of them; at 1.5: p < 1e-2 in 2.5 %,
        none below 1e-3; bench/README.md, "The score test calibrated").
    score_min_pool_s : float
        Seconds of pooled windows' data [s] the stint's windows' pool must
        hold before the score test speaks; until then (a young pool: after
        the first window, after a change) windows are tested by their fit,
        as with ``change_test='window'`` (:attr:`alpha`,
        :attr:`consecutive`, :attr:`count_unexplained`).  0: the score test
        from the first pooled window.  A pool of one or two short, weakly
        determined windows is where the score statistic meets data its
        point was not estimated from with the least to go on (measured:
        a false change in a young pool of two 20 s windows; bench/README.md,
        "The score test calibrated").
    """

    forgetting_s: float = 0.0
    alpha: float = 1e-3
    consecutive: int = 2
    pool_refused: bool = True
    scale_by_scatter: bool = True
    max_relative_std: float = 0.3
    min_windows_for_test: int = 1
    count_unexplained: bool = True
    linear: Tuple[str, ...] = ('T_I', 'T_L', 'tau_p')
    systematic: float = 0.05
    strong_alpha: float = 1e-8
    block_s: float = 0.0
    change_test: str = 'window'
    score_tail_s: float = 20.0
    score_alpha: float = 1e-4
    score_consecutive: int = 1
    score_inflation: float = 1.5
    score_min_pool_s: float = 60.0

    def __post_init__(self):
        forgetting = float(self.forgetting_s)
        if math.isnan(forgetting) or forgetting < 0:
            raise ValueError(f'forgetting_s must be 0 (off) or positive, got {forgetting!r}')
        if not 0.0 < float(self.alpha) < 1.0:
            raise ValueError(f'alpha must be in (0, 1), got {self.alpha!r}')
        if int(self.consecutive) < 1:
            raise ValueError(f'consecutive must be at least 1, got {self.consecutive!r}')
        if not float(self.max_relative_std) > 0:
            raise ValueError(f'max_relative_std must be positive, got '
                             f'{self.max_relative_std!r}')
        if int(self.min_windows_for_test) < 1:
            raise ValueError('min_windows_for_test must be at least 1')
        if not float(self.systematic) >= 0:
            raise ValueError(f'systematic must not be negative, got {self.systematic!r}')
        if not 0.0 <= float(self.strong_alpha) < 1.0:
            raise ValueError(f'strong_alpha must be in [0, 1), got {self.strong_alpha!r}')
        block = float(self.block_s)
        if math.isnan(block) or block < 0:
            raise ValueError(f'block_s must be 0 (off) or positive, got {block!r}')
        if self.change_test not in CHANGE_TESTS:
            raise ValueError(f'change_test must be one of {", ".join(CHANGE_TESTS)}, got '
                             f'{self.change_test!r}')
        tail = float(self.score_tail_s)
        if math.isnan(tail) or tail < 0:
            raise ValueError(f'score_tail_s must be 0 (the whole window) or positive, got '
                             f'{tail!r}')
        if not 0.0 < float(self.score_alpha) < 1.0:
            raise ValueError(f'score_alpha must be in (0, 1), got {self.score_alpha!r}')
        if int(self.score_consecutive) < 1:
            raise ValueError(f'score_consecutive must be at least 1, got '
                             f'{self.score_consecutive!r}')
        inflation = float(self.score_inflation)
        if not (math.isfinite(inflation) and inflation > 0):
            raise ValueError(f'score_inflation must be positive, got {inflation!r}')
        young = float(self.score_min_pool_s)
        if not (math.isfinite(young) and young >= 0):
            raise ValueError(f'score_min_pool_s must be 0 or positive, got {young!r}')

    @property
    def strong(self) -> float:
        """Return the p-value below which one window announces a change (0: never).

        ``min(strong_alpha, alpha ** 2)``: one window announces only far beyond
        the per-test threshold, also when ``alpha`` is set below ``strong_alpha``.
        """
        return min(float(self.strong_alpha), float(self.alpha) ** 2)

    @property
    def blocks(self) -> bool:
        """Whether pooled windows are refitted as blocks."""
        return 0.0 < float(self.block_s) < math.inf

    @property
    def forgetting(self) -> bool:
        """Whether old information is forgotten."""
        return 0.0 < float(self.forgetting_s) < math.inf


@dataclasses.dataclass(frozen=True)
class AccumulatedProfile:
    """The pooled profile of the current driver.

    Attributes
    ----------
    names : tuple of str
        :func:`quantity_names`.
    values : dict
        Pooled estimate by name (SI); ``nan`` where no pooled window informs it.
    std : dict
        One-sigma standard errors (delta method from the log covariance) by
        name; ``nan`` where uninformed.
    log_covariance : ndarray, shape (n, n)
        Covariance of the logs (``nan`` rows for uninformed quantities),
        scatter-scaled.
    data_s : float
        Seconds of data pooled since the stint began (the pooled windows'
        lengths, unweighted).
    effective_s : float
        The same weighted by the forgetting (equals ``data_s`` without it).
    windows : int
        Windows pooled since the stint began.
    stint_start_s : float
        Where the current driver's stint began [s]: the first stamp seen,
        or the estimated change time.
    end_s : float
        End of the newest pooled window [s].
    scatter_ratio : float
        ``R^2 = Q / dof`` of the pooled windows (``nan`` with one window).
    scale : float
        Factor applied to the covariance (``max(1, R^2)`` with
        :attr:`AccumulatorConfig.scale_by_scatter`, else 1).
    determined : dict
        By name: at least one pooled window (or block fit) determined it
        (else its standard error is at least the best window's).
    block_fits : int
        Block fits (:meth:`Accumulator.add_block`) in the pool now: closed
        blocks that had one, and the current block's.
    """

    names: Tuple[str, ...]
    values: Dict[str, float]
    std: Dict[str, float]
    log_covariance: np.ndarray
    data_s: float
    effective_s: float
    windows: int
    stint_start_s: float
    end_s: float
    scatter_ratio: float
    scale: float
    determined: Dict[str, bool] = dataclasses.field(default_factory=dict)
    block_fits: int = 0


@dataclasses.dataclass(frozen=True)
class HopUpdate:
    """What one window did to the accumulator (:meth:`Accumulator.add`).

    Attributes
    ----------
    window : WindowInformation or None
        The window in the accumulator's coordinates (``None``: no usable
        standard error, or no fit).
    tested : bool
        The window was compared with the pool.
    statistic : float
        ``chi2`` of the test (``nan`` when not tested).
    dof : int
        Its degrees of freedom (0 when not tested).
    threshold : float
        ``chi2.ppf(1 - alpha, dof)`` (``nan`` when not tested).
    p_value : float
        ``chi2.sf(statistic, dof)`` (``nan`` when not tested).
    exceeded : bool
        ``statistic > threshold``.
    change : bool
        A change was announced with this window (the pool restarted).
    pooled : bool
        The window's information went into the pool.
    note : str
        Why it was not pooled ('' when it was).
    profile : AccumulatedProfile or None
        The pool after this window (``None``: nothing pooled for the current
        driver yet).
    test : {'window', 'score', ''}
        Which test the window had: its fit (``'window'``, also with
        ``change_test='score'`` while the pool is young,
        :attr:`AccumulatorConfig.score_min_pool_s`), its score
        (``'score'``), or none (``''``).
    """

    window: Optional[WindowInformation]
    tested: bool
    statistic: float
    dof: int
    threshold: float
    p_value: float
    exceeded: bool
    change: bool
    pooled: bool
    note: str
    profile: Optional[AccumulatedProfile]
    test: str = ''


class _Sums:
    """Information sums of some pooled windows (or block fits), in the pool's coordinates."""

    def __init__(self, n: int):
        self.info = np.zeros((n, n))
        self.h = np.zeros(n)
        self.q = 0.0
        self.ranks = 0.0
        self.determined = np.zeros(n, dtype=int)       # pooled items determining each
        self.best_variance = np.full(n, np.inf)        # smallest item variance of each

    def add(self, window: 'WindowInformation', weight: float = 1.0) -> None:
        """Add one window's (or block fit's) information with a weight."""
        info = window.information() * weight
        phi = np.where(window.informed, window.coordinates, 0.0)
        self.info += info
        self.h += info @ phi
        self.q += float(phi @ info @ phi)
        self.ranks += weight * float(np.count_nonzero(window.informed))
        self.determined += window.determined
        with np.errstate(divide='ignore'):
            variance = np.where(window.informed, np.diag(window.covariance) / weight, np.inf)
        self.best_variance = np.minimum(self.best_variance, variance)

    def merge(self, other: '_Sums') -> None:
        """Add another set of sums to these."""
        self.info += other.info
        self.h += other.h
        self.q += other.q
        self.ranks += other.ranks
        self.determined += other.determined
        self.best_variance = np.minimum(self.best_variance, other.best_variance)

    def scale(self, w: float) -> None:
        """Weigh all the information by ``w`` (forgetting)."""
        self.info *= w
        self.h *= w
        self.q *= w
        self.ranks *= w

    def copy(self) -> '_Sums':
        """Return an independent copy."""
        out = _Sums(len(self.h))
        out.merge(self)
        return out


class Accumulator:
    """Information-form pool of one driver's windows with change detection.

    See the module docstring for the statistics.  Not thread-safe (the
    online estimator calls it under its lock).

    Parameters
    ----------
    config : AccumulatorConfig, optional
    """

    def __init__(self, config: Optional[AccumulatorConfig] = None):
        self.config = config if config is not None else AccumulatorConfig()
        self._names: Optional[Tuple[str, ...]] = None
        self.changes = 0
        self.windows_seen = 0
        self.windows_pooled = 0
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self, stint_start_s: float = math.nan, not_before_s: float = -math.inf) -> None:
        """Empty the pool (a new driver, a source restart, a model change).

        Parameters
        ----------
        stint_start_s : float
            Where the new stint begins [s] (``nan``: at the next window's start).
        not_before_s : float
            Pool only windows that start after this [s].
        """
        n = 0 if self._names is None else len(self._names)
        self._done = _Sums(n)              # everything pooled but the current block
        self._block = _Sums(n)             # the windows of the current block
        self._windows_sums = _Sums(n)      # every pooled window's own fit (the change test)
        self._tail = _Sums(n)              # the block's windows after its last refit
        self._block_fit: Optional[WindowInformation] = None    # the current block's refit
        self._block_fit_weight = 1.0
        self._block_start_s = math.nan
        self._block_end_s = math.nan
        self._block_data_s = 0.0
        self._block_windows = 0
        self._block_fits = 0               # block fits in the pool
        self._done_end_s = math.nan        # end of the last closed block
        self._data_s = 0.0
        self._effective_s = 0.0
        self._windows = 0
        self._time_s = -math.inf           # time the sums refer to (forgetting)
        self._last_end_s = float(not_before_s)
        self._last_pass_end_s = -math.inf
        self._exceedances = 0
        self._stint_start_s = float(stint_start_s)
        self._profile: Optional[AccumulatedProfile] = None

    @property
    def profile(self) -> Optional[AccumulatedProfile]:
        """Return the accumulated profile now (``None`` before the first pooled window)."""
        return self._profile

    def score_point(self) -> Optional[Tuple[Dict[str, float], np.ndarray]]:
        """Return where the score test evaluates new data: the windows' pool.

        Returns
        -------
        (dict, ndarray) or None
            The quantities (SI) of the information-weighted mean of the
            stint's pooled windows -- what the window test compares with --
            and its covariance in the pool's coordinates (scaled by the
            windows' scatter ratio where it exceeds 1, no systematic floor);
            ``None`` before :attr:`AccumulatorConfig.min_windows_for_test`
            windows are pooled.  A quantity no pooled window informs takes
            the profile's value (and is not tested: its pool variance is 0);
            a quantity pooled as a value that came out at or below 0 (a delay
            near the engine's floor) is taken at 1 ms.
        """
        if self._names is None or self._windows < self.config.min_windows_for_test:
            return None
        estimate, covariance, informed = self._pooled(self._windows_sums)
        _, scale = self._scatter(estimate, informed, self._windows_sums)
        profile = self._profile.values if self._profile is not None else {}
        values = {}
        for i, name in enumerate(self._names):
            if not informed[i]:
                values[name] = float(profile.get(name, math.nan))
            elif name in self.config.linear:
                values[name] = max(float(estimate[i]), 1e-3)
            else:
                values[name] = float(math.exp(estimate[i]))
        if not all(math.isfinite(v) and v > 0 for v in values.values()):
            return None
        return values, np.nan_to_num(covariance * scale)

    @property
    def score_speaks(self) -> bool:
        """Whether the next window is tested by its score (``change_test='score'``).

        True once the stint's pool holds
        :attr:`AccumulatorConfig.min_windows_for_test` windows and
        :attr:`AccumulatorConfig.score_min_pool_s` seconds of their data (to
        1 %: a window's stamps span one sample less than its length); before
        that, and with ``change_test='window'``, windows are tested by their
        fit.
        """
        return (self.config.change_test == 'score' and self._names is not None
                and self._windows >= self.config.min_windows_for_test
                and self._data_s >= (1.0 - _BLOCK_GAP) * float(self.config.score_min_pool_s))

    @property
    def block_start_s(self) -> float:
        """First stamp [s] of the current block's data (``nan``: no block)."""
        return self._block_start_s

    def block_due(self) -> Optional[Tuple[float, float]]:
        """Return the span of the current block if it wants a fit of all its data.

        Returns
        -------
        tuple of float or None
            ``(start_s, end_s)`` [s] (the stamps of the block's first and last
            sample) when blocks are on, the current block holds two windows
            or more and its last fit (if any) does not reach its end; else
            ``None``.
        """
        if not self.config.blocks or self._block_windows < 2:
            return None
        if self._block_fit is not None and self._block_fit.end_s >= self._block_end_s - 1e-9:
            return None
        return self._block_start_s, self._block_end_s

    def add_block(self, result, start_s: float, end_s: float,
                  reason: Optional[str] = None) -> bool:
        """Let the fit of the current block's data stand for its windows.

        Parameters
        ----------
        result : FitResult or None
            A fit of all the samples from ``start_s`` to ``end_s`` (one window).
        start_s, end_s : float
            Its first and last stamp [s]: :meth:`block_due`'s span.
        reason : str or None
            Why the caller's policy rejects the fit (``None``: accepted); a fit
            refused only for not determining the driver is used, as a window.

        Returns
        -------
        bool
            The fit now stands for the block (the profile is updated); false
            when it is not the current block's, may not be pooled
            (:meth:`poolable`) or has no usable standard error (the block then
            keeps its windows' estimates, or its previous fit).
        """
        span = self.block_due()
        if span is None or result is None:
            return False
        tolerance = 1e-3 * max(1.0, span[1] - span[0])
        if abs(start_s - span[0]) > tolerance or abs(end_s - span[1]) > tolerance:
            return False
        ok, _ = self.poolable(result, reason)
        if not ok:
            return False
        window = window_information(result, start_s, end_s, self.config.max_relative_std,
                                    tuple(self.config.linear))
        if window is None or window.names != self._names:
            return False
        self._decay(end_s)
        if self._block_fit is None:
            self._block_fits += 1
        self._block_fit = window
        self._block_fit_weight = 1.0
        self._tail = _Sums(len(self._names))
        self._profile = self._make_profile()
        return True

    def _decay(self, now_s: float) -> None:
        if self.config.forgetting and math.isfinite(self._time_s) and now_s > self._time_s:
            w = math.exp(-(now_s - self._time_s) / float(self.config.forgetting_s))
            self._done.scale(w)
            self._block.scale(w)
            self._tail.scale(w)
            self._windows_sums.scale(w)
            self._block_fit_weight *= w
            self._effective_s *= w
        self._time_s = max(self._time_s, now_s)

    def _total(self) -> _Sums:
        """Return the sums of the pool: what is done, and the current block's refit or windows."""
        total = self._done.copy()
        if self._held():
            pass
        elif self._block_fit is not None:
            total.add(self._block_fit, self._block_fit_weight)
            total.merge(self._tail)
        else:
            total.merge(self._block)
        return total

    def _held(self) -> bool:
        """Whether the current block is held back (out of the profile) for now.

        After a closed block, a short block's estimate would count beside a
        long block's fit with a standard error that depends on where it
        landed (weakly determined quantities: an estimate near 0 states a
        small error in seconds); measured on simulated drives, a 60 s block
        beside a 240 s one raised the error of three of eight drivers from
        2-6 % to 12-18 %.  A new block enters once it holds half of
        ``block_s`` of data.
        """
        return (self.config.blocks and self._block_windows > 0
                and self._block_data_s < 0.5 * float(self.config.block_s)
                and bool(np.any(np.diag(self._done.info) > 0)))

    def _close_block(self) -> None:
        """Move the current block (its refit, else its windows) to what is done."""
        if self._block_fit is not None:
            self._done.add(self._block_fit, self._block_fit_weight)
            self._done.merge(self._tail)
        else:
            self._done.merge(self._block)
        n = len(self._done.h)
        self._done_end_s = self._block_end_s
        self._block = _Sums(n)
        self._tail = _Sums(n)
        self._block_fit = None
        self._block_fit_weight = 1.0
        self._block_start_s = self._block_end_s = math.nan
        self._block_data_s = 0.0
        self._block_windows = 0

    def _pooled(self, total: Optional[_Sums] = None
                ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return (estimate, covariance, informed) of the pool (unscaled)."""
        total = self._total() if total is None else total
        n = len(self._names)
        informed = np.diag(total.info) > 0
        estimate = np.full(n, np.nan)
        covariance = np.full((n, n), np.nan)
        idx = np.flatnonzero(informed)
        if idx.size:
            block = total.info[np.ix_(idx, idx)]
            cov = np.linalg.pinv(0.5 * (block + block.T), hermitian=True)
            estimate[idx] = cov @ total.h[idx]
            covariance[np.ix_(idx, idx)] = cov
        return estimate, covariance, informed

    def _scatter(self, estimate: np.ndarray, informed: np.ndarray,
                 total: Optional[_Sums] = None) -> Tuple[float, float]:
        """Return ``(R^2, scale)`` of the pooled windows' scatter."""
        total = self._total() if total is None else total
        idx = np.flatnonzero(informed)
        dof = total.ranks - idx.size
        if dof < 0.5 or not idx.size:
            return math.nan, 1.0
        q = total.q - float(total.h[idx] @ estimate[idx])
        ratio = max(q, 0.0) / dof
        scale = max(1.0, ratio) if self.config.scale_by_scatter else 1.0
        return ratio, scale

    def _make_profile(self) -> AccumulatedProfile:
        total = self._total()
        estimate, covariance, informed = self._pooled(total)
        ratio, scale = self._scatter(estimate, informed, total)
        covariance = covariance * scale
        # a quantity no pooled window determined is not narrowed below the best window's
        # error: such windows' errors are far from Gaussian (estimates at the floor, a
        # bias the window's own error hides); their rows and columns are scaled up
        widen = np.ones(len(self._names))
        for i in np.flatnonzero(informed & (total.determined == 0)):
            if np.isfinite(total.best_variance[i]) and covariance[i, i] > 0:
                widen[i] = math.sqrt(max(1.0, total.best_variance[i] / covariance[i, i]))
        covariance = covariance * np.outer(widen, widen)
        # the systematic floor: errors common to every window of a driver do not average out
        floor = float(self.config.systematic)
        if floor > 0:
            for i, name in enumerate(self._names):
                if informed[i]:
                    unit = abs(estimate[i]) if name in self.config.linear else 1.0
                    covariance[i, i] += (floor * unit) ** 2
        values, std = {}, {}
        for i, name in enumerate(self._names):
            if informed[i] and name in self.config.linear:
                values[name] = float(estimate[i])
                std[name] = math.sqrt(max(covariance[i, i], 0.0))
            elif informed[i]:
                value = float(math.exp(estimate[i]))
                values[name] = value
                std[name] = value * math.sqrt(max(covariance[i, i], 0.0))
            else:
                values[name] = std[name] = math.nan
        determined = {name: bool(total.determined[i]) for i, name in enumerate(self._names)}
        held = self._held()
        data_s = self._data_s - (self._block_data_s if held else 0.0)
        effective_s = self._effective_s - (self._block_data_s if held else 0.0)
        end_s = self._done_end_s if held else self._last_end_s
        windows = self._windows - (self._block_windows if held else 0)
        return AccumulatedProfile(self._names, values, std, covariance, data_s, effective_s,
                                  windows, self._stint_start_s, end_s, ratio, scale, determined,
                                  self._block_fits)

    # ------------------------------------------------------------------ test
    def _test(self, window: WindowInformation) -> Tuple[float, int, float, float]:
        """Return (statistic, dof, threshold, p-value) of the window against the windows' pool."""
        # against the windows' own pool (module docstring): with blocks off it is the pool
        estimate, covariance, informed = self._pooled(self._windows_sums)
        _, scale = self._scatter(estimate, informed, self._windows_sums)
        use = window.determined & informed
        idx = np.flatnonzero(use)
        if not idx.size:
            return math.nan, 0, math.nan, math.nan
        d = window.coordinates[idx] - estimate[idx]
        S = scale * (window.covariance[np.ix_(idx, idx)] + covariance[np.ix_(idx, idx)])
        statistic = float(d @ np.linalg.solve(S, d))
        dof = int(idx.size)
        return (statistic, dof) + _chi2_threshold_and_p(statistic, dof, self.config.alpha)

    def _score_test(self, score, point) -> Tuple[float, int, float, float]:
        """Return (statistic, dof, threshold, p-value) of a window's score (score_statistic)."""
        values, covariance = point
        if tuple(score.names) != tuple(self._names):
            return math.nan, 0, math.nan, math.nan
        statistic, dof = score_statistic(score, values, covariance, tuple(self.config.linear),
                                         inflation=float(self.config.score_inflation))
        if not dof or not math.isfinite(statistic):
            return math.nan, 0, math.nan, math.nan
        return (statistic, dof) + _chi2_threshold_and_p(statistic, dof, self.config.score_alpha)

    # ------------------------------------------------------------------ update
    def poolable(self, result, reason: Optional[str]) -> Tuple[bool, str]:
        """Return whether a window's fit may be pooled, and why not.

        Parameters
        ----------
        result : FitResult or None
        reason : str or None
            Why the window was rejected (``None``: accepted).
        """
        if result is None:
            return False, reason or 'no fit'
        if reason is None:
            return True, ''
        refusal = getattr(result, 'refusal', None)
        if (self.config.pool_refused and refusal and reason == refusal
                and refusal.startswith(NOT_DETERMINED_PREFIX) and result.stable):
            return True, ''
        return False, f'rejected: {reason}'

    def add(self, result, start_s: float, end_s: float,
            reason: Optional[str] = None, score=None) -> HopUpdate:
        """Take one window's fit: test it against the pool, pool it if it may be.

        Parameters
        ----------
        result : FitResult or None
            The window's (last) fit; ``None`` when the fit failed.
        start_s, end_s : float
            Stamps of the window's first and last sample [s].
        reason : str or None
            Why the online estimator rejected the window (``None``: accepted).
        score : PoolScore, optional
            With :attr:`AccumulatorConfig.change_test` ``'score'``: the score
            of the window's newest data at :meth:`score_point` (made by the
            caller, :func:`steer_estimator.estimation.pool_score`); the window
            is tested with it (:func:`score_statistic`).  Without it such a
            window is not tested.

        Returns
        -------
        HopUpdate
        """
        self.windows_seen += 1
        window = None
        if result is not None:
            window = window_information(result, start_s, end_s, self.config.max_relative_std,
                                        tuple(self.config.linear))
        if window is not None and window.names != self._names:
            self._names = window.names          # a model change: nothing pooled carries over
            self.reset(self._stint_start_s, self._last_end_s)
        if math.isnan(self._stint_start_s):
            self._stint_start_s = float(start_s)
        ok, note = self.poolable(result, reason)
        if window is None and ok:
            ok, note = False, 'no usable standard error'
        tested = exceeded = change = False
        statistic, dof, threshold, p_value = math.nan, 0, math.nan, math.nan
        stable = result is not None and bool(getattr(result, 'stable', False))
        refusal = getattr(result, 'refusal', None) if result is not None else None
        by_score = self.score_speaks      # a young pool: the window test (score_min_pool_s)
        unexplained = (self.config.count_unexplained and not by_score and result is not None
                       and reason is not None
                       and not (reason == refusal and refusal.startswith(NOT_DETERMINED_PREFIX)))
        consecutive = self.config.score_consecutive if by_score else self.config.consecutive
        point = self.score_point() if by_score and score is not None else None
        if self._windows >= self.config.min_windows_for_test and (
                unexplained or (window is not None and stable) or point is not None):
            self._decay(end_s)
            if by_score:
                if point is not None:
                    statistic, dof, threshold, p_value = self._score_test(score, point)
            elif window is not None and stable:
                statistic, dof, threshold, p_value = self._test(window)
            tested = dof > 0 or unexplained
            exceeded = unexplained or (tested and statistic > threshold)
            if tested and not exceeded:
                self._exceedances = 0
                self._last_pass_end_s = float(end_s)
            elif exceeded:
                self._exceedances += 1
                strong = dof > 0 and p_value < self.config.strong
                if self._exceedances >= consecutive or strong:
                    change = True
        if change:
            self.changes += 1
            # the switch came after the last window that passed (or after the pool's data)
            begin = max(self._last_pass_end_s, self._last_end_s)
            self.reset(begin, begin)
            note = f'change: the pool restarts with windows after {begin:.2f} s'
            ok = False
        elif exceeded and unexplained:
            ok, note = False, f'not explained by the pooled driver ({reason})'
        elif exceeded:
            ok, note = False, 'inconsistent with the pool (not pooled)'
        pooled = False
        if ok and start_s - self._last_end_s <= 1e-6:
            note = ('overlaps the last pooled window' if self._windows else
                    'starts before the current stint')
        elif ok:
            self._decay(end_s)
            if self.config.blocks:
                contiguous = (self._block_windows > 0 and start_s - self._block_end_s
                              <= _BLOCK_GAP * window.duration + 1e-6)
                if self._block_windows and (
                        not contiguous or self._block_data_s + window.duration
                        > float(self.config.block_s) * (1.0 + _BLOCK_GAP)):
                    self._close_block()
                if not self._block_windows:
                    self._block_start_s = float(start_s)
                self._block.add(window)
                self._tail.add(window)
                self._block_end_s = float(end_s)
                self._block_data_s += window.duration
                self._block_windows += 1
            else:
                self._done.add(window)
            self._windows_sums.add(window)
            self._data_s += window.duration
            self._effective_s += window.duration
            self._windows += 1
            self._last_end_s = float(end_s)
            self.windows_pooled += 1
            self._profile = self._make_profile()
            pooled = True
            note = ''
        elif self._profile is not None and self.config.forgetting:
            self._profile = self._make_profile()
        return HopUpdate(window, tested, statistic, dof, threshold, p_value, exceeded, change,
                         pooled, note, self._profile,
                         ('score' if by_score else 'window') if tested else '')
