"""A small vectorized real-coded genetic algorithm (thesis sections 3-1-1 and 3-2).

Why not a library.  The cost of a generation here is one compiled
simulation call for the whole population (~16 ms for 200 members of a 60 s
window); the genetic operators below are a few vectorized numpy lines (well
under 1 ms).  PyGAD can hand its fitness function a batch
(``fitness_batch_size``), but it maximizes a fitness (a cost needs a
transform anyway), keeps its population bookkeeping in Python lists and runs
its crossover and mutation as Python loops over the offspring (Python-level
overhead per generation that this design avoids; not measured here, as
PyGAD is not a dependency of this workspace).  DEAP evaluates one individual per
call.  The thesis specifies the operators exactly, and written out they are
about forty lines that can be read and tested directly.

The algorithm, generation by generation:

1. **Initial population**: ``population_size`` members drawn uniformly
   within the bounds (``space='linear'``, the thesis), log-uniformly
   (``space='log'``), or each gene from either with probability 1/2
   (``space='mixed'``).
2. **Elitism**: the ``elite_count`` best members are copied unchanged into
   the next generation (and not re-evaluated).  The default 10 is 5 % of the
   population, MATLAB ``ga``'s default ``EliteCount``.
3. **Fitness transform** valid for minimization (a cost is not a fitness):
   ``'rank'`` (default, MATLAB's ``fitscalingrank``): the member of rank
   ``r`` (1 = lowest cost) gets fitness ``1/sqrt(r)``, insensitive to the
   scale of the costs and to the finite penalties of diverging members;
   ``'inverse'``: ``1 / (1 + cost / median(cost))``.
4. **Fitness-proportionate selection** (roulette wheel): each parent is drawn
   with probability ``f_i / sum f``.
5. **Scattered crossover** with probability ``crossover_probability`` per
   pair of parents: a random binary mask picks each gene of child 1 from
   parent 1 (mask 1) or parent 2 (mask 0), child 2 the other way; without
   crossover the children are copies of the parents.
6. **Uniform mutation**: every gene of every child mutates with probability
   ``mutation_probability`` to a value drawn uniformly within its bounds
   (with the distribution of ``space``).  Children therefore stay within the
   bounds, as do crossover children (genes are copied, not blended).
7. Stop after ``generations`` generations.

Islands (``islands > 1``, a departure from the thesis): the population is
split into independent sub-populations; steps 2 to 6 run within each island
and all islands' children are evaluated in the same batched call.  The
thesis's single population collapses onto one lineage (rank selection plus
gene-copying crossover): for Table 3-3 set 2, after 10 generations 82 % and
after 20 generations 90 % of the members are within 5 % of the best in every
gene, so its best member and its runners-up lie in one basin; islands give
Levenberg-Marquardt starts in several.

Evaluations: ``population_size + generations * (population_size -
elite_count)`` (19,200 for the defaults, about the thesis's 20,000; with
islands, each island keeps at least one elite).  All
randomness comes from one ``numpy.random.Generator``: a seed reproduces a run.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Optional

import numpy as np

__all__ = [
    'GAResult',
    'FITNESS_TRANSFORMS',
    'SPACES',
    'fitness_from_costs',
    'initial_population',
    'scattered_crossover',
    'uniform_mutation',
    'roulette_select',
    'run_ga',
    'MemoizedCosts',
]

FITNESS_TRANSFORMS = ('rank', 'inverse')
#: Distributions of the initial population and of mutations.
SPACES = ('linear', 'log', 'mixed')


@dataclasses.dataclass
class GAResult:
    """Outcome of :func:`run_ga`.

    Attributes
    ----------
    best : ndarray, shape (n,)
        Lowest-cost member found.
    best_cost : float
    history : ndarray, shape (generations + 1,)
        Best cost of the initial population and after each generation.
    population : ndarray, shape (population_size, n)
        Final population, sorted by increasing cost.
    costs : ndarray, shape (population_size,)
        Costs of ``population``.
    evaluations : int
        Number of cost evaluations (simulations).
    archive : ndarray, shape (evaluations, n)
        Every member evaluated, in evaluation order.
    archive_costs : ndarray, shape (evaluations,)
        Their costs.
    island_best : ndarray, shape (islands, n)
        Best member of each island, by increasing cost.
    island_best_costs : ndarray, shape (islands,)
        Their costs.
    """

    best: np.ndarray
    best_cost: float
    history: np.ndarray
    population: np.ndarray
    costs: np.ndarray
    evaluations: int
    archive: np.ndarray
    archive_costs: np.ndarray
    island_best: np.ndarray
    island_best_costs: np.ndarray

    def distinct_starts(self, count: int, min_distance: float = 0.5) -> np.ndarray:
        """Pick up to ``count`` good members far apart, for local refinement.

        Greedy over all evaluated members by increasing cost: a member is
        taken when its distance in ``log`` parameters to every member taken
        already is at least ``min_distance`` (0.5 = a factor of 1.65 in one
        parameter).  The first is always :attr:`best`.

        Parameters
        ----------
        count : int
            Maximum number of members returned.
        min_distance : float
            Minimum Euclidean distance between ``log`` parameter vectors.

        Returns
        -------
        ndarray, shape (k, n), k <= count
        """
        order = np.argsort(self.archive_costs, kind='stable')
        chosen = []
        with np.errstate(divide='ignore', invalid='ignore'):
            logs = np.log(np.abs(self.archive[order]))
        for index, log_member in zip(order, logs):
            if len(chosen) >= count:
                break
            if all(np.linalg.norm(log_member - c) >= min_distance for _, c in chosen):
                chosen.append((index, log_member))
        return self.archive[[i for i, _ in chosen]].copy()


def _check_bounds(lower, upper, space):
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    if lower.shape != upper.shape or lower.ndim != 1:
        raise ValueError('lower and upper bounds must be vectors of the same length')
    if not np.all(np.isfinite(lower) & np.isfinite(upper) & (upper > lower)):
        raise ValueError('bounds must be finite with upper > lower')
    if space in ('log', 'mixed') and np.any(lower <= 0):
        raise ValueError(f"space={space!r} needs positive lower bounds")
    if space not in SPACES:
        raise ValueError(f"unknown space {space!r}: expected one of {', '.join(SPACES)}")
    return lower, upper


def _uniform(rng, lower, upper, shape, space):
    if space == 'linear':
        return rng.uniform(lower, upper, shape)
    logs = np.exp(rng.uniform(np.log(lower), np.log(upper), shape))
    if space == 'log':
        return logs
    linear = rng.uniform(lower, upper, shape)
    return np.where(rng.random(shape) < 0.5, linear, logs)


def initial_population(rng: np.random.Generator, lower, upper, size: int,
                       space: str = 'linear') -> np.ndarray:
    """Members drawn uniformly (or log-uniformly) within the bounds, shape (size, n)."""
    lower, upper = _check_bounds(lower, upper, space)
    return _uniform(rng, lower, upper, (size, lower.size), space)


def fitness_from_costs(costs, transform: str = 'rank') -> np.ndarray:
    """Turn costs (lower is better) into positive fitnesses (higher is better).

    Parameters
    ----------
    costs : array_like, shape (P,)
        Finite costs.
    transform : {'rank', 'inverse'}
        See the module docstring.
    """
    costs = np.asarray(costs, dtype=float)
    if transform == 'rank':
        ranks = np.empty(costs.size)
        ranks[np.argsort(costs, kind='stable')] = np.arange(1, costs.size + 1)
        return 1.0 / np.sqrt(ranks)
    if transform == 'inverse':
        reference = float(np.median(costs))
        if reference <= 0:
            reference = float(np.max(costs)) or 1.0
        return 1.0 / (1.0 + costs / reference)
    raise ValueError(f'unknown fitness transform {transform!r}: expected one of '
                     f'{", ".join(FITNESS_TRANSFORMS)}')


def roulette_select(rng: np.random.Generator, fitness, count: int) -> np.ndarray:
    """Fitness-proportionate selection: ``count`` indices, ``p_i = f_i / sum f``."""
    fitness = np.asarray(fitness, dtype=float)
    return rng.choice(fitness.size, size=count, p=fitness / fitness.sum())


def scattered_crossover(rng: np.random.Generator, parents_a, parents_b,
                        probability: float):
    """Scattered crossover of pairs of parents (thesis section 3-1-1).

    Parameters
    ----------
    parents_a, parents_b : ndarray, shape (pairs, n)
    probability : float
        Probability that a pair is crossed; otherwise the children are copies.

    Returns
    -------
    (ndarray, ndarray)
        The two children of every pair, each of shape (pairs, n).
    """
    pairs, n = parents_a.shape
    crossed = rng.random(pairs) < probability
    mask = (rng.random((pairs, n)) < 0.5) | ~crossed[:, None]
    return (np.where(mask, parents_a, parents_b), np.where(mask, parents_b, parents_a))


def uniform_mutation(rng: np.random.Generator, members, lower, upper, probability: float,
                     space: str = 'linear') -> np.ndarray:
    """Replace each gene with probability ``probability`` by a uniform draw within bounds."""
    lower, upper = _check_bounds(lower, upper, space)
    mutate = rng.random(members.shape) < probability
    draws = _uniform(rng, lower, upper, members.shape, space)
    return np.where(mutate, draws, members)


def run_ga(cost_function: Callable[[np.ndarray], np.ndarray], lower, upper,
           rng: np.random.Generator, population_size: int = 200, generations: int = 100,
           crossover_probability: float = 0.7, mutation_probability: float = 0.01,
           elite_count: int = 10, fitness_transform: str = 'rank', space: str = 'linear',
           progress: Optional[Callable[[int, int, float], None]] = None,
           islands: int = 1) -> GAResult:
    """Minimize ``cost_function`` with the genetic algorithm of the module docstring.

    Parameters
    ----------
    cost_function : callable
        ``cost_function(members (P, n)) -> costs (P,)``, finite, lower is
        better; called once per generation with the whole batch of new
        members (of every island).
    lower, upper : array_like, shape (n,)
        Bounds of the genes.
    rng : numpy.random.Generator
        Source of all randomness.
    population_size : int
        Members in all islands together.
    generations : int
        Number of generations after the initial population.
    crossover_probability : float
        Probability that a pair of parents is crossed.
    mutation_probability : float
        Per-gene mutation probability.
    elite_count : int
        Members copied unchanged into the next generation, ``0 <= elite_count
        < population_size``; shared out over the islands as evenly as
        possible (at least one per island when positive).
    fitness_transform : {'rank', 'inverse'}
        Cost-to-fitness transform of the selection.
    space : {'linear', 'log', 'mixed'}
        Distribution of the initial population and of mutations.
    progress : callable, optional
        ``progress(generation, generations, best_cost)`` after each generation.
    islands : int
        Independent sub-populations of about ``population_size / islands``
        members each (at least 2; no migration): selection and crossover
        stay within an island, so the islands settle in different basins,
        while all of them are still evaluated in one batched call per
        generation.  1 is the thesis's single population.

    Returns
    -------
    GAResult
    """
    lower, upper = _check_bounds(lower, upper, space)
    if population_size < 2:
        raise ValueError(f'population_size must be at least 2, got {population_size}')
    if generations < 0:
        raise ValueError(f'generations must not be negative, got {generations}')
    if not 0 <= elite_count < population_size:
        raise ValueError(f'elite_count must be in [0, population_size), got {elite_count}')
    if islands < 1 or population_size // islands < 2:
        raise ValueError(f'islands must split the population into islands of at least 2 '
                         f'members, got {islands} islands for {population_size}')
    # Island i holds members edges[i]:edges[i + 1] (sizes differ by at most one).
    edges = np.linspace(0, population_size, islands + 1).round().astype(int)
    sizes = np.diff(edges)
    shares = np.diff(np.linspace(0, elite_count, islands + 1).round().astype(int))
    elites_per_island = [0 if elite_count == 0 else min(max(1, int(share)), size - 1)
                         for share, size in zip(shares, sizes)]
    population = initial_population(rng, lower, upper, population_size, space)
    costs = _checked_costs(cost_function, population)
    evaluations = population_size
    archive, archive_costs = [population], [costs]
    history = [float(costs.min())]
    n_children = [size - elites for size, elites in zip(sizes, elites_per_island)]
    child_edges = np.concatenate([[0], np.cumsum(n_children)])
    for generation in range(1, generations + 1):
        elites, elite_costs, children = [], [], []
        for island in range(islands):
            members = population[edges[island]:edges[island + 1]]
            member_costs = costs[edges[island]:edges[island + 1]]
            order = np.argsort(member_costs, kind='stable')[:elites_per_island[island]]
            elites.append(members[order])
            elite_costs.append(member_costs[order])
            fitness = fitness_from_costs(member_costs, fitness_transform)
            n_pairs = (n_children[island] + 1) // 2
            chosen = roulette_select(rng, fitness, 2 * n_pairs)
            child_a, child_b = scattered_crossover(rng, members[chosen[:n_pairs]],
                                                   members[chosen[n_pairs:]],
                                                   crossover_probability)
            children.append(np.concatenate([child_a, child_b])[:n_children[island]])
        children = uniform_mutation(rng, np.concatenate(children), lower, upper,
                                    mutation_probability, space)
        child_costs = _checked_costs(cost_function, children)
        evaluations += children.shape[0]
        archive.append(children)
        archive_costs.append(child_costs)
        population = np.concatenate([
            np.concatenate([elites[i], children[child_edges[i]:child_edges[i + 1]]])
            for i in range(islands)])
        costs = np.concatenate([
            np.concatenate([elite_costs[i], child_costs[child_edges[i]:child_edges[i + 1]]])
            for i in range(islands)])
        history.append(float(costs.min()))
        if progress is not None:
            progress(generation, generations, history[-1])
    island_best = np.array([population[edges[i] + np.argmin(costs[edges[i]:edges[i + 1]])]
                            for i in range(islands)])
    island_best_costs = np.array([costs[edges[i]:edges[i + 1]].min() for i in range(islands)])
    by_cost = np.argsort(island_best_costs, kind='stable')
    order = np.argsort(costs, kind='stable')
    population, costs = population[order], costs[order]
    return GAResult(population[0].copy(), float(costs[0]), np.array(history), population,
                    costs, evaluations, np.concatenate(archive), np.concatenate(archive_costs),
                    island_best[by_cost], island_best_costs[by_cost])


class MemoizedCosts:
    """A batched cost function that evaluates every distinct member only once.

    Children that are copies of their parents (no crossover, no mutation)
    are common: with the closed-loop method's defaults (crossover 0.7,
    mutation 0.1 per gene) only about 40 % of the members a GA run
    evaluates are distinct.  A repeated member gets the cost it got before;
    the cost function sees only the new distinct members of each batch.
    The GA's course is unchanged as long as the cost of a member does not
    depend on the other members of its batch (the closed-loop method's
    profile costs are computed member by member: the same bits).

    Parameters
    ----------
    cost_function : callable
        ``cost_function(members (P, n)) -> costs (P,)``, deterministic and
        member by member.

    Attributes
    ----------
    evaluated : int
        Members passed to ``cost_function`` so far.
    """

    def __init__(self, cost_function: Callable[[np.ndarray], np.ndarray]):
        self._cost_function = cost_function
        self._known = {}
        self.evaluated = 0

    def __call__(self, members) -> np.ndarray:
        """Return the costs of ``members`` (P, n), computing only the unseen ones."""
        members = np.ascontiguousarray(members, dtype=float)
        keys = [row.tobytes() for row in members]
        new = {}
        for index, key in enumerate(keys):
            if key not in self._known and key not in new:
                new[key] = index
        if new:
            costs = np.asarray(self._cost_function(members[list(new.values())]), dtype=float)
            if costs.shape != (len(new),):
                raise ValueError(f'cost_function returned shape {costs.shape}, expected '
                                 f'({len(new)},)')
            self._known.update(zip(new, costs.tolist()))
            self.evaluated += len(new)
        return np.array([self._known[key] for key in keys])


def _checked_costs(cost_function, members):
    costs = np.asarray(cost_function(members), dtype=float)
    if costs.shape != (members.shape[0],):
        raise ValueError(f'cost_function returned shape {costs.shape}, expected '
                         f'({members.shape[0]},)')
    if not np.all(np.isfinite(costs)):
        raise ValueError('cost_function returned non-finite costs; penalize invalid members '
                         'with a finite cost')
    return costs
