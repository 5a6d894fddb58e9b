"""
Moves between a fleet's routes: the iterated local search of the ``joint`` team method.

The Team Orienteering Problem's local search, on every robot's route at once:
a descent shortens each route (2-opt, Or-opt: :mod:`nco2_ros.search.tsp_moves`),
inserts unvisited sites by reward per added cost into whichever route has
room, relocates a site to another route or exchanges the ends of two routes
to one goal (2-opt*) where that shortens the two together, replaces a visited
site by an unvisited one of more reward (or of as much at less cost), and
squeezes a site into a route it overfills when shortening the route then
makes it fit.  Between descents a ruin (a stretch of each route, a cluster of
nearby sites, or sites at random) is removed and the descent repairs it,
first inserting by randomly perturbed ratios; the best routes found are
kept, the current ones accepted within a threshold of the best that shrinks
to nothing by the deadline.

A move is screened by its routes' cost proxy (length plus service, which
kappa 1 makes the exact cost): a route whose proxy is not below the least
proxy of a path of that robot found infeasible is not tried.  A move is kept
only when the robot's exact check (``nco2_ros.core.risk.failure_probability``:
exact, or fresh Monte Carlo without a closed form) admits every route it
changes, so stochastic cost models and budget samples keep ``P_f``.

Shapes: V vertices, U unvisited sites, m edges of a route.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Sequence

import numpy as np
import torch

from nco2_ros.core.risk import failure_probability
from nco2_ros.core.stop import Deadline
from nco2_ros.search.tsp_moves import shortened
from nco2_ros.solver.route_kernels import cheapest_insertions, traded_costs

_EPS = 1e-9  # a move must save at least this much cost to count as shorter
_CHECKS = 6  # exact checks per move step: the screened candidates after these rarely fit
_RUIN_SHARE = 0.3  # the most of the visited sites a ruin removes
# The acceptance threshold, of the best reward: at the start; it shrinks linearly to 0.
_THRESHOLD = 0.1
# A repair's first insertions rank by reward ** a (a uniform in [1, _EXPONENT]) times a
# uniform factor in 1 -+ _NOISE, per added cost: repairs that differ, some led by the
# best sites (Chao's set 4 at 2 s per robot: 0.987 of best-known without, 0.992 with, on
# its four hardest instances).
_NOISE = 0.4
_EXPONENT = 2.0
_SQUEEZE = 0.05  # squeeze: sites that overfill a route by at most this share of its reach
_SQUEEZES = 8  # squeeze: the best of them by ratio tried


@dataclass(frozen=True)
class SearchResult:
    """The best routes found (global vertex indices) and how the search went."""

    paths: tuple[tuple[int, ...], ...]
    iterations: int  # ruin-and-repair rounds
    improvements: int  # rounds that found better routes than the best so far


def improve_routes(team, paths: Sequence[Sequence[int]], deadline: Deadline,
                   rng: np.random.Generator, generator: torch.Generator,
                   evaluation_samples: int, rounds: int | None = None) -> SearchResult:
    """
    Improve a team's feasible routes until ``deadline`` (bounded); see the module docstring.

    ``paths`` (one per robot, each meeting its ``P_f``, no site on two) are the
    start; the result's routes collect at least as much reward.  ``rng`` draws the
    ruins, ``generator`` any Monte Carlo check; ``rounds`` caps the ruin-and-repair
    rounds (the same seeds then give the same routes when the deadline does not cut).
    """
    fleet = _Fleet(team, paths, generator, evaluation_samples)
    fleet.descend(deadline)
    best = fleet.snapshot()
    iterations = improvements = 0
    span = max(deadline.left(), 1e-9)
    while (not deadline.passed() and (rounds is None or iterations < rounds)
           and fleet.unvisited().size and fleet.visited_count()):
        removed = fleet.ruin(rng)
        fleet.descend(deadline, tabu=removed, rng=rng)
        iterations += 1
        current = fleet.snapshot()
        if current.better_than(best):
            best = current
            improvements += 1
        threshold = _THRESHOLD * best.reward * max(deadline.left(), 0.0) / span
        if current.reward < best.reward - threshold - _EPS:
            fleet.restore(best)
    return SearchResult(best.paths, iterations, improvements)


@dataclass(frozen=True)
class _Snapshot:
    paths: tuple[tuple[int, ...], ...]
    reward: float
    cost: float  # the routes' proxies summed: of equal rewards, the shorter is better

    def better_than(self, other: _Snapshot) -> bool:
        return self.reward > other.reward + _EPS or (
            self.reward > other.reward - _EPS and self.cost < other.cost - _EPS)


class _Fleet:
    """The routes under search: paths, their proxies, which sites are visited."""

    def __init__(self, team, paths, generator, evaluation_samples) -> None:
        self.robots = team.robots
        self.d = team.robots[0].distances
        self.rewards = team.robots[0].rewards
        self.symmetric = team.robots[0].symmetric
        self.services = [robot.service for robot in team.robots]
        sites = np.zeros(self.d.shape[0], dtype=bool)
        sites[list(team.sites)] = True
        self.sites = sites & (self.rewards > 0.0)
        self.generator = generator
        self.samples = evaluation_samples
        self.reach = [math.inf] * len(paths)  # the least proxy of a path found infeasible
        self.checked: list[dict[tuple[int, ...], bool]] = [{} for _ in paths]
        self.paths = [list(map(int, path)) for path in paths]
        self.costs = [self.cost(k, path) for k, path in enumerate(self.paths)]
        self.visited = np.zeros(self.d.shape[0], dtype=bool)
        for path in self.paths:
            self.visited[path[1:-1]] = True
        self.changed = set(range(len(paths)))  # the routes not shortened since they changed

    # -- bookkeeping ------------------------------------------------------------------------

    def cost(self, k: int, path: Sequence[int]) -> float:
        nodes = np.asarray(path)
        return float(self.d[nodes[:-1], nodes[1:]].sum() + self.services[k][nodes[1:]].sum())

    def feasible(self, k: int, path: Sequence[int]) -> bool:
        """Whether robot ``k``'s exact check admits ``path`` (remembered; lowers the reach)."""
        key = tuple(path)
        known = self.checked[k].get(key)
        if known is None:
            robot = self.robots[k]
            known = failure_probability(robot, key, self.generator,
                                        self.samples).probability <= robot.p_f
            self.checked[k][key] = known
            if not known:
                self.reach[k] = min(self.reach[k], self.cost(k, key))
        return known

    def set_paths(self, changes: dict[int, list[int]]) -> None:
        """Give each robot ``k`` of ``changes`` its new path (sites may move between them)."""
        for k in changes:
            self.visited[self.paths[k][1:-1]] = False
        for k, path in changes.items():
            self.paths[k] = path
            self.visited[path[1:-1]] = True
            self.costs[k] = self.cost(k, path)
            self.changed.add(k)

    def unvisited(self) -> np.ndarray:
        return np.flatnonzero(self.sites & ~self.visited)

    def visited_count(self) -> int:
        return int(self.visited.sum())

    def snapshot(self) -> _Snapshot:
        return _Snapshot(tuple(tuple(path) for path in self.paths),
                         float(sum(self.rewards[path[1:-1]].sum() for path in self.paths)),
                         float(sum(self.costs)))

    def restore(self, snapshot: _Snapshot) -> None:
        self.set_paths({k: list(path) for k, path in enumerate(snapshot.paths)})

    def insertions(self, k: int, path: Sequence[int],
                   vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return each vertex's cheapest insertion into robot ``k``'s ``path``: cost, edge."""
        return cheapest_insertions(np.asarray(path, dtype=np.int64), vertices, self.d,
                                   self.services[k])

    # -- the descent ------------------------------------------------------------------------

    def descend(self, deadline: Deadline, tabu: np.ndarray | None = None,
                rng: np.random.Generator | None = None) -> None:
        """
        Apply the moves until none improves (or the deadline).

        ``tabu``: sites the first insertions leave out; ``rng``: the first
        insertions rank by ratios scaled by random factors (repairs that differ).
        """
        while not deadline.passed():
            self.shorten_changed()
            inserted = self.insert(deadline, tabu, rng)
            tabu = rng = None
            self.shorten_changed()
            if not (self.relocate() or self.cross() or self.replace() or self.squeeze()) \
                    and not inserted:
                return

    def shorten_changed(self) -> None:
        while self.changed:
            self.shorten(self.changed.pop())

    def shorten(self, k: int) -> bool:
        """Shorten robot ``k``'s route by 2-opt and Or-opt; kept only if it still passes."""
        path = self.paths[k]
        shorter = shortened(np.asarray(path, dtype=np.int64), self.d, self.symmetric).tolist()
        if shorter == path:
            return False
        if self.feasible(k, shorter):
            self.set_paths({k: shorter})
            self.changed.discard(k)  # shortened as far as these moves go
        return True

    def insert(self, deadline: Deadline, tabu: np.ndarray | None = None,
               rng: np.random.Generator | None = None) -> bool:
        """Insert unvisited sites, best reward per added cost first, while any route has room."""
        unvisited = self.unvisited()
        if tabu is not None and tabu.size:
            unvisited = unvisited[~np.isin(unvisited, tabu)]
        if not unvisited.size:
            return False
        rewards = self.rewards[unvisited]
        if rng is not None:
            rewards = rewards ** rng.uniform(1.0, _EXPONENT) * (
                1.0 + _NOISE * (2.0 * rng.random(rewards.size) - 1.0))
        cheapest = np.empty((len(self.paths), unvisited.size))  # each site's into each route
        edges = np.empty((len(self.paths), unvisited.size), dtype=np.int64)

        def refresh(k: int) -> None:  # only the route that grew changes its insertions
            cheapest[k], edges[k] = self.insertions(k, self.paths[k], unvisited)

        for k in range(len(self.paths)):
            refresh(k)
        free = np.ones(unvisited.size, dtype=bool)
        inserted = False
        while not deadline.passed():
            room = (np.asarray(self.costs)[:, None] + cheapest < np.asarray(self.reach)[:, None])
            room &= free[None, :]
            options = np.flatnonzero(room)
            if not options.size:
                break
            ratio = (rewards[None, :] / np.maximum(cheapest, _EPS)).ravel()[options]
            options = options[np.argsort(-ratio, kind='stable')[:_CHECKS]]
            for k, u in zip(*np.unravel_index(options, room.shape)):
                path = self.paths[k]
                grown = path[:edges[k, u] + 1] + [int(unvisited[u])] + path[edges[k, u] + 1:]
                if self.feasible(int(k), grown):
                    self.set_paths({int(k): grown})
                    free[u] = False
                    refresh(int(k))
                    inserted = True
                    break
                # The reach fell to this proxy, but a rounding of the screen's may pass it.
                cheapest[k, u] = np.inf
        return inserted

    def squeeze(self) -> bool:
        """Insert a site into a route it overfills when shortening the route makes it fit."""
        unvisited = self.unvisited()
        if not unvisited.size:
            return False
        options = []  # (ratio, robot, edge, vertex)
        for k, path in enumerate(self.paths):
            if not math.isfinite(self.reach[k]):
                continue  # nothing found too long yet: insert() has room left to try
            cheapest, edge = self.insertions(k, path, unvisited)
            over = self.costs[k] + cheapest
            near = np.flatnonzero((over >= self.reach[k])
                                  & (over < (1.0 + _SQUEEZE) * self.reach[k]))
            ratio = self.rewards[unvisited[near]] / np.maximum(cheapest[near], _EPS)
            options += zip(ratio, [k] * near.size, edge[near], unvisited[near])
        options.sort(key=lambda option: -option[0])
        for _, k, edge, vertex in options[:_SQUEEZES]:
            path = self.paths[k]
            grown = path[:edge + 1] + [int(vertex)] + path[edge + 1:]
            shorter = shortened(np.asarray(grown, dtype=np.int64), self.d, self.symmetric)
            if self.cost(k, shorter) < self.reach[k] and self.feasible(k, shorter.tolist()):
                self.set_paths({k: shorter.tolist()})
                self.changed.discard(k)
                return True
        return False

    def relocate(self) -> bool:
        """Move one site to another route where the two routes' cost falls most."""
        best, move = -_EPS, None
        for giver, path in enumerate(self.paths):
            if len(path) < 3:
                continue
            nodes = np.asarray(path)
            inner = nodes[1:-1]
            saved = (self.d[nodes[:-2], inner] + self.d[inner, nodes[2:]]
                     - self.d[nodes[:-2], nodes[2:]] + self.services[giver][inner])
            for taker, other in enumerate(self.paths):
                if taker == giver:
                    continue
                cheapest, edge = self.insertions(taker, other, inner)
                delta = np.where(self.costs[taker] + cheapest < self.reach[taker],
                                 cheapest - saved, np.inf)
                i = int(np.argmin(delta))
                if delta[i] < best:
                    best, move = delta[i], (giver, i + 1, taker, int(edge[i]))
        if move is None:
            return False
        giver, position, taker, edge = move
        vertex = self.paths[giver][position]
        left = self.paths[giver][:position] + self.paths[giver][position + 1:]
        grown = self.paths[taker][:edge + 1] + [vertex] + self.paths[taker][edge + 1:]
        if self.feasible(giver, left) and self.feasible(taker, grown):
            self.set_paths({giver: left, taker: grown})
            return True
        return False

    def traded(self, k: int, position: int, vertex: int, edge: int) -> list[int]:
        """Return robot ``k``'s path with ``position``'s site traded for ``vertex`` at ``edge``."""
        path = self.paths[k]
        left = path[:position] + path[position + 1:]
        at = position - 1 if edge < 0 else edge
        return left[:at + 1] + [int(vertex)] + left[at + 1:]

    def replace(self) -> bool:
        """Trade a visited site for an unvisited one of more reward, or as much at less cost."""
        unvisited = self.unvisited()
        if not unvisited.size:
            return False
        options = []  # (gain, cost, robot, position, vertex, edge in the path without it)
        for k, path in enumerate(self.paths):
            if len(path) < 3:
                continue
            cost, edges = traded_costs(np.asarray(path, dtype=np.int64), unvisited, self.d,
                                       self.services[k], self.costs[k])
            gain = self.rewards[unvisited][None, :] - self.rewards[path[1:-1]][:, None]
            good = (cost < self.reach[k]) & ((gain > _EPS) | (
                (gain > -_EPS) & (cost < self.costs[k] - _EPS)))
            i, u = np.nonzero(good)
            ahead = np.lexsort((cost[i, u], -gain[i, u]))[:_CHECKS]
            i, u = i[ahead], u[ahead]
            options += zip(gain[i, u], cost[i, u], [k] * i.size, i + 1, unvisited[u],
                           edges[i, u])
        options.sort(key=lambda option: (-option[0], option[1]))
        for _, _, k, position, vertex, edge in options[:_CHECKS]:
            traded = self.traded(k, int(position), vertex, int(edge))
            if self.feasible(k, traded):
                self.set_paths({k: traded})
                return True
        return False

    def cross(self) -> bool:
        """Exchange the ends of two routes to one goal (2-opt*) where their cost falls most."""
        best, move = -_EPS, None
        for a, b in ((a, b) for a in range(len(self.paths)) for b in range(a + 1, len(self.paths))
                     if self.robots[a].goal == self.robots[b].goal):
            one, other = np.asarray(self.paths[a]), np.asarray(self.paths[b])
            # Cost up to and after each position: route a keeps one[:i + 1], takes other[j + 1:].
            head_a, head_b = self.split_costs(a, one)[0], self.split_costs(b, other)[0]
            into_a, into_b = self.split_costs(a, other)[1], self.split_costs(b, one)[1]
            new_a = (head_a[:-1, None] + self.d[one[:-1, None], other[1:]]
                     + (into_a[1:] + self.services[a][other[1:]])[None, :])
            new_b = (head_b[None, :-1] + self.d[other[None, :-1], one[1:, None]]
                     + (into_b[1:] + self.services[b][one[1:]])[:, None])
            delta = new_a + new_b - self.costs[a] - self.costs[b]
            delta[(new_a >= self.reach[a]) | (new_b >= self.reach[b])] = np.inf
            i, j = np.unravel_index(int(np.argmin(delta)), delta.shape)
            if delta[i, j] < best:
                best, move = delta[i, j], (a, b, int(i), int(j))
        if move is None:
            return False
        a, b, i, j = move
        one, other = self.paths[a], self.paths[b]
        path_a, path_b = one[:i + 1] + other[j + 1:], other[:j + 1] + one[i + 1:]
        if self.feasible(a, path_a) and self.feasible(b, path_b):
            self.set_paths({a: path_a, b: path_b})
            return True
        return False

    def split_costs(self, k: int, nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return robot ``k``'s cost of ``nodes`` up to each position and from each one on."""
        edges = self.d[nodes[:-1], nodes[1:]] + self.services[k][nodes[1:]]
        head = np.concatenate(([0.0], np.cumsum(edges)))
        return head, head[-1] - head

    # -- the ruin ---------------------------------------------------------------------------

    def ruin(self, rng: np.random.Generator) -> np.ndarray:
        """Remove some visited sites: a stretch of each route, a cluster, or random ones."""
        visited = np.flatnonzero(self.visited)
        count = int(rng.integers(1, max(2, int(_RUIN_SHARE * visited.size)) + 1))
        kind = rng.integers(3)
        if kind == 0:
            removed = set()
            for path in self.paths:
                if len(path) > 2:
                    first = int(rng.integers(1, len(path) - 1))
                    removed.update(path[first:min(first + count, len(path) - 1)])
        elif kind == 1:
            centre = int(rng.choice(visited))
            order = np.argsort(self.d[centre, visited], kind='stable')
            removed = set(visited[order[:count]].tolist())
        else:
            removed = set(rng.choice(visited, size=min(count, visited.size),
                                     replace=False).tolist())
        for k, path in enumerate(self.paths):
            kept = [path[0], *(v for v in path[1:-1] if v not in removed), path[-1]]
            if len(kept) != len(path) and self.feasible(k, kept):
                self.set_paths({k: kept})
        return np.array(sorted(removed), dtype=np.int64)
