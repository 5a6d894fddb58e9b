"""
Where the iterated local search restarts: perturbed, clustered and rebuilt paths.

An ordinary restart drops a random share of the path (scattered or a run) and
inserts a few random vertices; a clustering restart brings in a rich cluster
that ratio insertion never reaches one site at a time; after many descents
without a better path, bold restarts replace a run of the path by a larger
cluster or rebuild the path from a cluster or from a sample of sites across
the graph.  Each returns a path for the next descent to improve; a rebuilt
path meets ``P_f`` (or is the direct path).

Shapes: N vertices, m path edges.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from nco2_ros.search import tsp_moves
from nco2_ros.search.checker import NEIGHBOURS, PathChecker
from nco2_ros.search.insertion import cheapest_position, drop_ratios

_PERTURB_SHARE = 0.3  # most of the path's vertices an iterated-search restart drops
# Vertices a clustering restart inserts: a random one and its free nearest, CLUSTER_SIZE of them;
# once a chain's best has not improved for CLUSTER_PATIENCE descents, between CLUSTER_SIZE and
# CLUSTER_MAX (uniform), replacing a run of as many consecutive path vertices, or with
# probability CLUSTER_REBUILD all of them (a path rebuilt from the cluster); such a bold
# restart is undone unless its descent beats the chain's best.  Bold restarts from the start
# cost kroB100-gen2 at 30 descents (test_search_moves) 0.96-0.98 of EA4OP's score in median
# (0.996 without).  OPLib's weak instances (pr264-gen3, pr226-gen2, gr96-gen3, ...: the
# route must move from one cluster to another), 5 s, seeds 0-4: 0.959-0.963 of EA4OP's score
# in geometric mean with clusters of 4 only, 0.979-0.986 with sizes to 30 and the cut;
# pr264-gen3 over 11 seeds 0.942 on average without rebuilds, 0.976 with 0.2 of them
# (benchmarks/results/oplib/cluster_restarts.md).
CLUSTER_SIZE = 4
CLUSTER_MAX = 30
CLUSTER_REBUILD = 0.2
CLUSTER_PATIENCE = 20
# Of the rebuilds, this share starts from a random sample of sites across the graph
# (sampled_rebuild), the others from one cluster.  Six of OPLib's weakest instances, seeds 0-5,
# 5 s, geometric mean of EA4OP's score: 0.965 before, 0.975 with equal-reward swaps, 0.966 with
# sampled rebuilds, 0.976 with both; pr136-gen1 0.958 / 0.967 / 0.974 / 0.979
# (benchmarks/results/oplib/basin_moves.md).
SAMPLED_REBUILD = 0.5


def perturbed(path: list[int], checker: PathChecker, generator: np.random.Generator,
              weights: np.ndarray | None = None, stale: int = 0) -> tuple[list[int], bool]:
    """
    Restart from the path with a random share of it dropped, or with a cluster added.

    Drops are followed by up to three random vertices inserted where they fit.
    A third of the restarts drop vertices anywhere on the path, a third a run of
    consecutive ones: scattered drops are mostly refilled by the vertices just
    dropped (each is the cheapest insertion where it stood), while a run cut out
    of the path leaves its stretch far from the path for the refill to leave
    behind, another part of the graph to fill from.  The last third adds a
    cluster instead (:func:`clustered`).
    """
    kind = int(generator.integers(3))
    if kind == 2:
        return clustered(path, checker, generator, stale), stale >= CLUSTER_PATIENCE
    return dropped(path, checker, generator, weights, run=kind == 1), False


def dropped(path: list[int], checker: PathChecker, generator: np.random.Generator,
            weights: np.ndarray | None = None, run: bool = False) -> list[int]:
    """
    Return the path with a random share of its vertices dropped and a few random ones added.

    ``run``: the dropped vertices are consecutive.  Up to three vertices (drawn
    in proportion to ``weights``) go in at their cheapest positions where the
    path still meets ``P_f``.
    """
    interior = len(path) - 2
    if interior > 0:
        # Between one and a share of the vertices (at least two, so short paths can change).
        most = max(2, math.ceil(_PERTURB_SHARE * interior))
        drop = min(int(generator.integers(1, most + 1)), interior)
        if run:
            first = int(generator.integers(interior - drop + 1)) + 1
            removed = set(range(first, first + drop))
        else:
            removed = set((generator.permutation(interior)[:drop] + 1).tolist())
        path = [vertex for position, vertex in enumerate(path) if position not in removed]
    d = checker.problem.distances
    outside = checker.outside(path, rewarding_only=False)
    # Random rather than best-ratio vertices: the next descent starts somewhere new.
    order = random_order(outside, generator, weights)
    for vertex in outside[order][:3]:
        k = cheapest_position(d, path, int(vertex))
        candidate = path[:k] + [int(vertex)] + path[k:]
        if checker.feasible(candidate):
            path = candidate
    return path


def random_order(vertices: np.ndarray, generator: np.random.Generator,
                 weights: np.ndarray | None) -> np.ndarray:
    """
    Return a random order of ``vertices``, drawn in proportion to ``weights`` if any.

    Drawn without replacement (Efraimidis and Spirakis: the order of the keys
    ``log(U) / w``, the order successive weighted draws give); vertices of weight
    0 come last, in a uniform order.
    """
    if weights is None or vertices.size == 0 or weights[vertices].sum() <= 0.0:
        return generator.permutation(vertices.size)
    w = weights[vertices].astype(np.float64)
    keys = np.full(vertices.size, -np.inf)
    positive = w > 0.0
    keys[positive] = np.log(generator.random(int(positive.sum()))) / w[positive]
    order = np.argsort(-keys, kind='stable')
    zero = np.flatnonzero(~positive)
    if zero.size:
        order[-zero.size:] = generator.permutation(zero)
    return order


def clustered(path: list[int], checker: PathChecker, generator: np.random.Generator,
              stale: int = 0) -> list[int]:
    """
    Insert a random vertex and its free nearest neighbours whatever the risk, then repair.

    A lone vertex far from the path costs its whole detour, so ratio insertion
    never reaches a rich cluster that only pays once several of its vertices
    are on the path (OPLib's clustered pr graphs).
    After ``stale >= CLUSTER_PATIENCE`` descents without a better path the
    cluster has a random size, and one of more than ``CLUSTER_SIZE`` vertices
    takes the place of a random run of as many consecutive path vertices (or,
    now and then, of the whole path), so the route can move from one cluster
    to another.
    The cluster goes in at its cheapest positions, tour moves shorten the path,
    and the vertices of least reward per length saved are dropped until the path
    meets ``P_f`` again (the direct path when nothing else does).
    """
    problem = checker.problem
    outside = checker.outside(path)
    if outside.size == 0:
        return path
    # In proportion to reward, not to the heatmap's visits: those lie where the walk went, and
    # the cluster worth reaching is one it missed (OPLib gen3, far sites worth most, 150-300
    # sites at 2 s: 0.975 of EA4OP's score in geometric mean against 0.965 with the visits;
    # gen1-2 level).
    seed = int(outside[random_order(outside, generator, problem.rewards)[0]])
    free = checker.rewarding.copy()
    free[path] = False
    size = CLUSTER_SIZE
    if stale >= CLUSTER_PATIENCE:
        size = int(generator.integers(CLUSTER_SIZE, max(CLUSTER_SIZE, CLUSTER_MAX) + 1))
        if generator.random() < CLUSTER_REBUILD:
            if generator.random() < SAMPLED_REBUILD:
                return sampled_rebuild(path, checker, generator)
            path = [path[0], path[-1]]
    near = problem.nearest(NEIGHBOURS if size <= NEIGHBOURS else CLUSTER_MAX)[seed]
    cluster = [seed] + [int(v) for v in near[free[near]][:size - 1]]
    interior = len(path) - 2
    if interior > 0 and size > CLUSTER_SIZE:
        cut = min(len(cluster), interior)
        first = int(generator.integers(interior - cut + 1)) + 1
        path = path[:first] + path[first + cut:]
    return repaired(path, cluster, checker)


def sampled_rebuild(path: list[int], checker: PathChecker,
                    generator: np.random.Generator) -> list[int]:
    """
    Return a path rebuilt from a random sample of sites, as EA4OP seeds its population.

    Between half and twice as many sites as ``path`` visits, drawn in proportion
    to reward, go in at their cheapest positions; tour moves shorten the path and
    the least reward per length saved is dropped until ``P_f`` is met.  Unlike a
    cluster, the sample spans the graph, so the rebuilt path can be one loop
    through regions the current one never joins (pr136's unit scores: two blocks
    of sites, the best route a loop through both).
    """
    problem = checker.problem
    free = checker.outside([path[0], path[-1]])
    interior = max(len(path) - 2, CLUSTER_SIZE)
    count = min(int(generator.integers(interior // 2, 2 * interior + 1)), free.size)
    sample = free[random_order(free, generator, problem.rewards)[:count]]
    return repaired([path[0], path[-1]], [int(v) for v in sample], checker)


def repaired(path: list[int], vertices: Sequence[int], checker: PathChecker) -> list[int]:
    """Insert ``vertices`` at their cheapest positions, shorten, drop until ``P_f`` is met."""
    problem = checker.problem
    for vertex in vertices:
        k = cheapest_position(problem.distances, path, vertex)
        path = path[:k] + [vertex] + path[k:]
    if len(path) >= 4:
        path = tsp_moves.shortened(
            np.array(path), problem.distances, problem.symmetric,
            problem.nearest(tsp_moves.OR_OPT_NEIGHBOURS), checker.nearest,
            checker.deadline).tolist()
    while len(path) > 2 and not checker.feasible(path) and not checker.deadline.passed():
        k = int(np.argmin(drop_ratios(path, problem.distances, problem.rewards))) + 1
        path = path[:k] + path[k + 1:]
    return path
