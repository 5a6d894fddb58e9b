"""
Geodesics on a drivable grid: distance fields, pairwise drivable distances and their routes.

Geodesics come from SciPy's Dijkstra over the lattice of the drivable grid
(:mod:`nco2_ros.maps.grid`): every distance field is one Dijkstra over it, or a
compiled search that stops at a given reach.  Every distance is the length of a
route made of lattice edges, connectors and straight joins, so the planner's
distances are what the robot drives along the published route.  Against the
geodesic of the full cell grid, the thinned lattice's legs differ by at most
1.4 % on the test orchard (``test_grid.py``).

Points that cannot be placed, and pairs in different connected components, are
reported as unreachable (infinite distance) with the reason, never given a
finite cost.

Shapes: L lattice nodes, M source points (sites and goal), n points.
"""

from __future__ import annotations

from dataclasses import dataclass
import heapq
import math

import numba
import numpy as np
import scipy.sparse
import scipy.spatial
from scipy.sparse.csgraph import dijkstra

from nco2_ros.maps.grid import DrivableGrid, JOIN_SLACK, Joint
from nco2_ros.maps.polylines import simplify

_FROM_SOURCE = -1  # predecessor of the lattice nodes a source connects to directly


def warm_up() -> None:
    """Load the compiled bounded search (~0.4 s the first time in a process)."""
    graph = scipy.sparse.csr_matrix(np.array([[0.0, 1.0], [1.0, 0.0]]))
    _bounded_search(graph.indptr, graph.indices, graph.data, np.array([0]), np.array([0.5]),
                    2.0, np.full(2, np.inf))


@numba.njit(cache=True, nogil=True)
def _bounded_search(indptr, indices, weights, starts, start_lengths, limit, scratch):
    """
    Dijkstra from a point joined to lattice ``starts``, up to ``limit`` meters.

    Returns the nodes settled (sorted), their distances and predecessors
    (``_FROM_SOURCE`` for the starts).  ``scratch`` (shape (L,), all inf) holds
    tentative distances and is left all inf again.
    """
    heap = [(0.0, 0, 0)]  # (distance, node, predecessor)
    heap.pop()
    touched = []
    for k in range(starts.size):
        if start_lengths[k] <= limit and start_lengths[k] < scratch[starts[k]]:
            scratch[starts[k]] = start_lengths[k]
            touched.append(starts[k])
            heapq.heappush(heap, (start_lengths[k], np.int64(starts[k]), np.int64(-1)))
    settled_nodes, settled_lengths, settled_previous = [], [], []
    while heap:
        length, node, previous = heapq.heappop(heap)
        if length > scratch[node]:
            continue  # a stale entry: the node was settled shorter (weights are >= 0)
        settled_nodes.append(node)
        settled_lengths.append(length)
        settled_previous.append(previous)
        for edge in range(indptr[node], indptr[node + 1]):
            step = np.int64(indices[edge])
            further = length + weights[edge]
            if further <= limit and further < scratch[step]:
                if scratch[step] == np.inf:
                    touched.append(step)
                scratch[step] = further
                heapq.heappush(heap, (further, step, np.int64(node)))
    for node in touched:
        scratch[node] = np.inf
    nodes = np.array(settled_nodes, dtype=np.int32)
    order = np.argsort(nodes)
    return (nodes[order], np.array(settled_lengths)[order],
            np.array(settled_previous, dtype=np.int32)[order])


@dataclass(frozen=True, eq=False)
class SourceField:
    """
    Geodesic distances from one source point to every lattice node, or to those in reach.

    A bounded field (``nodes`` given) holds the nodes its search reached within
    ``reach`` meters, sorted; every other node is inf to it.
    """

    position: np.ndarray  # drivable position of the source
    distance: np.ndarray  # shape: (L,) or (F,) at nodes, inf where unreachable
    predecessor: np.ndarray  # previous node towards the source (-1: the source), as distance
    nodes: np.ndarray | None = None  # shape: (F,), the nodes a bounded field holds
    reach: float = math.inf  # meters the search went (inf: the whole lattice)

    def at(self, nodes: np.ndarray) -> np.ndarray:
        """Return the distances to lattice ``nodes`` (inf where this field does not reach)."""
        if self.nodes is None:
            return self.distance[nodes]
        if self.nodes.size == 0:
            return np.full(len(nodes), np.inf)
        index = np.searchsorted(self.nodes, nodes).clip(max=self.nodes.size - 1)
        return np.where(self.nodes[index] == nodes, self.distance[index], np.inf)

    def _previous(self, node: int) -> int:
        if self.nodes is None:
            return int(self.predecessor[node])
        return int(self.predecessor[np.searchsorted(self.nodes, node)])

    def distance_to(self, joint: Joint) -> tuple[float, int]:
        """Geodesic distance to a joined point and the lattice node the route enters it from."""
        if not joint.reachable:
            return math.inf, -1
        via = self.at(joint.nodes) + joint.lengths
        best = int(via.argmin())
        if via[best] > self.reach:
            # Beyond its reach a bounded field may miss the shortest connector: not exact.
            return math.inf, -1
        return float(via[best]), int(joint.nodes[best])

    def route_from(self, joint: Joint, grid: DrivableGrid) -> np.ndarray:
        """Simplified polyline from the joined point to this source: shape (k, 2)."""
        distance, node = self.distance_to(joint)
        if not math.isfinite(distance):
            raise ValueError('the source is unreachable from this point')
        chain = [joint.position]
        while node != _FROM_SOURCE:
            chain.append(grid.node_xy[node])
            node = self._previous(node)
        chain.append(self.position)
        return simplify(np.array(chain))


def source_fields(grid: DrivableGrid, joints: list[Joint],
                  reach: np.ndarray | None = None) -> list[SourceField | None]:
    """
    One distance field per joined point (None where it cannot be placed).

    Each source is an extra node with edges *out* onto the lattice only, so no
    search passes through another source and each field depends on its own
    point alone (the node caches them per site).  Batched Dijkstras.  With
    ``reach`` (meters, one per joint; inf: everywhere) a search stops there
    and its field keeps the nodes it reached only: a few thousand instead
    of the lattice, for fields that need to reach their neighbours only.
    """
    placed = [m for m, joint in enumerate(joints) if joint.reachable]
    fields: list[SourceField | None] = [None] * len(joints)
    if not placed:
        return fields
    reach = np.full(len(joints), np.inf) if reach is None else np.asarray(reach, float)
    whole = [m for m in placed if math.isinf(reach[m])]
    if whole:
        lattice_tails, lattice_heads, lattice_lengths = grid.lattice_edges
        sizes = [joints[m].nodes.size for m in whole]
        tails = [lattice_tails, lattice_heads,
                 np.repeat(grid.num_nodes + np.arange(len(whole)), sizes)]
        heads = [lattice_heads, lattice_tails, *(joints[m].nodes for m in whole)]
        lengths = [lattice_lengths, lattice_lengths, *(joints[m].lengths for m in whole)]
        size = grid.num_nodes + len(whole)
        graph = scipy.sparse.csr_matrix(
            (np.concatenate(lengths), (np.concatenate(tails), np.concatenate(heads))),
            shape=(size, size))
        # SciPy's rows are dense (B, L + M): a batch is kept to ~64 MB.
        batch = max(1, (64 << 20) // (12 * size))
        for first in range(0, len(whole), batch):
            offsets = np.arange(first, min(first + batch, len(whole)))
            distance, predecessor = dijkstra(graph, directed=True,
                                             indices=grid.num_nodes + offsets,
                                             return_predecessors=True)
            for row, offset in enumerate(offsets):
                previous = predecessor[row, :grid.num_nodes].astype(np.int32)
                previous[previous >= grid.num_nodes] = _FROM_SOURCE
                fields[whole[offset]] = SourceField(
                    joints[whole[offset]].position, distance[row, :grid.num_nodes],
                    previous)
    # A bounded search settles a few hundred nodes: a dense row per source would cost
    # more than the search (SciPy's limit still fills all L), so these run here.
    lattice = grid.lattice
    scratch = np.full(grid.num_nodes, np.inf)
    for m in placed:
        if math.isinf(reach[m]):
            continue
        nodes, lengths, previous = _bounded_search(
            lattice.indptr, lattice.indices, lattice.data, joints[m].nodes,
            joints[m].lengths, float(reach[m]), scratch)
        fields[m] = SourceField(joints[m].position, lengths, previous, nodes,
                                float(reach[m]))
    return fields


@dataclass(frozen=True, eq=False)
class Geodesics:
    """
    Drivable distances between points and the routes between them.

    With bounded fields, a pair that neither field reaches is joined through a
    hub (a point with a field over the whole lattice: the goal and a few
    sites spread over the map): ``via[i, j]`` names it, and the distance is the
    length of that two-leg route, longer than the geodesic but drivable.
    """

    grid: DrivableGrid
    joints: list[Joint]
    fields: list[SourceField | None]  # one per point, or None where only routes *from* it matter
    distances: np.ndarray  # shape: (n, n), inf where unreachable
    direct: frozenset[tuple[int, int]] = frozenset()  # pairs joined by one straight segment
    via: np.ndarray | None = None  # shape: (n, n), the hub a pair's route passes (-1: none)

    @property
    def hubs(self) -> list[int]:
        """Return the points whose fields cover the whole lattice."""
        return [i for i, field in enumerate(self.fields)
                if field is not None and field.nodes is None]

    def distance_from(self, point, b: int) -> float:
        """
        Drivable distance from a new point to point ``b`` (which must have a field).

        The same rules as :func:`geodesics`: through the lattice, or straight when
        the two are near and nothing is in between, or through a hub when ``b``'s
        field does not reach the point; inf if it cannot be placed.
        """
        if self.fields[b] is None:
            return math.inf
        row, _, _ = joined_row(self.grid, self.grid.join(point), self)
        return float(row[b])

    def route(self, a: int, b: int) -> np.ndarray:
        """Simplified polyline from point ``a`` to point ``b``."""
        if a == b:
            return np.array([self.joints[a].position])
        if (a, b) in self.direct:
            return np.array([self.joints[a].position, self.joints[b].position])
        hub = -1 if self.via is None else int(self.via[a, b])
        if hub >= 0:
            return np.vstack([self.route(a, hub), self.route(hub, b)[1:]])
        into = self.fields[b]
        if into is not None and math.isfinite(into.distance_to(self.joints[a])[0]):
            return into.route_from(self.joints[a], self.grid)
        # The lattice is undirected: a's field, which reaches b, gives the route backwards.
        return self.fields[a].route_from(self.joints[b], self.grid)[::-1]


def geodesics(grid: DrivableGrid, points, fields: list[SourceField | None] | None = None,
              joints: list[Joint] | None = None) -> Geodesics:
    """
    Pairwise drivable distances between points.

    ``fields`` (one per point, None where a point needs none, e.g. the robot:
    routes only start there) may come from a cache; without them all are
    computed.  Entry ``[i, j]`` is the route length from ``i`` to ``j`` measured by
    the field of ``j`` (or of ``i``); inf where neither reaches.  Bounded fields
    are read for the points within their reach only, and pairs neither reaches
    are joined through the best hub (see :class:`Geodesics`).
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    joints = joints if joints is not None else grid.join_many(points)
    if fields is None:
        fields = source_fields(grid, joints)
    n = len(points)
    distances = np.full((n, n), np.inf)
    placed = np.array([i for i, joint in enumerate(joints) if joint.reachable], dtype=np.int64)
    positions = np.array([joint.position if joint.reachable else (np.nan, np.nan)
                          for joint in joints])  # shape: (n, 2)
    if placed.size:
        # All connectors of all placed points in one array, cut per point by reduceat.
        counts = np.array([joints[i].nodes.size for i in placed])
        nodes = np.concatenate([joints[i].nodes for i in placed])
        lengths = np.concatenate([joints[i].lengths for i in placed])
        cuts = np.cumsum(counts) - counts
        for j, field in enumerate(fields):
            if field is not None and field.nodes is None:
                distances[placed, j] = np.minimum.reduceat(field.at(nodes) + lengths, cuts)
        bounded = [j for j, field in enumerate(fields)
                   if field is not None and field.nodes is not None]
        if bounded:
            _read_bounded(grid, fields, bounded, placed, positions, counts, nodes, lengths,
                          distances)
    distances = np.fmin(distances, distances.T)  # the lattice is undirected
    # Near points see each other: a free straight segment beats the lattice's detour via
    # block centres, which matters on short legs.
    reach = grid.straight_reach
    pairs = scipy.spatial.cKDTree(positions[placed]).query_pairs(
        reach, output_type='ndarray') if placed.size else np.zeros((0, 2), dtype=np.int64)
    direct = set()
    if pairs.size:
        i, j = placed[pairs[:, 0]], placed[pairs[:, 1]]
        straight = np.hypot(*(positions[i] - positions[j]).T)
        shorter = straight < distances[i, j]
        i, j, straight = i[shorter], j[shorter], straight[shorter]
        free = grid.boxes_free(positions[i], positions[j])
        i, j, straight = i[free], j[free], straight[free]
        distances[i, j] = distances[j, i] = straight
        direct = {(int(a), int(b)) for a, b in zip(i, j)} | {(int(b), int(a))
                                                             for a, b in zip(i, j)}
    np.fill_diagonal(distances, [0.0 if joint.reachable else np.inf for joint in joints])
    via = _through_hubs(distances, [h for h, field in enumerate(fields)
                                    if field is not None and field.nodes is None]) \
        if any(field is not None and field.nodes is not None for field in fields) else None
    distances.setflags(write=False)  # a problem on every point keeps it, no copy
    return Geodesics(grid, joints, fields, distances, frozenset(direct), via)


def _read_bounded(grid, fields, bounded, placed, positions, counts, nodes, lengths, distances):
    """
    Enter into ``distances[i, j]`` what bounded field ``j`` says of each point ``i`` it reaches.

    All fields at once: a route of length <= reach is no longer than reach as the
    crow flies (connectors add at most a few lattice steps at each end), so the
    points to read lie in a ball around each source; their connectors are
    looked up in every field's sorted nodes, keyed ``field * L + node``.
    """
    slack = JOIN_SLACK * grid.block * grid.resolution
    reach = np.array([fields[j].reach for j in bounded]) + slack
    balls = scipy.spatial.cKDTree(positions[placed]).query_ball_point(positions[bounded], reach)
    near = np.concatenate([np.asarray(ball, dtype=np.int64) for ball in balls])  # into placed
    source = np.repeat(np.arange(len(bounded)), [len(ball) for ball in balls])  # into bounded
    if near.size == 0:
        return
    sizes = counts[near]
    cuts = np.cumsum(counts) - counts
    # shape: (C,), every connector of every near point, gathered out of the ragged arrays
    picked = np.repeat(cuts[near] - np.cumsum(sizes) + sizes, sizes) + np.arange(sizes.sum())
    owner = np.repeat(source, sizes)  # shape: (C,)
    size = grid.num_nodes
    keys = np.concatenate([k * size + fields[j].nodes.astype(np.int64)
                           for k, j in enumerate(bounded)])
    values = np.concatenate([fields[j].distance for j in bounded])
    if keys.size == 0:
        return
    asked = owner * size + nodes[picked]
    index = np.searchsorted(keys, asked).clip(max=keys.size - 1)
    found = np.where(keys[index] == asked, values[index], np.inf) + lengths[picked]
    best = np.minimum.reduceat(found, np.cumsum(sizes) - sizes)  # shape: (pairs,)
    # Beyond its reach a field may miss a point's shortest connector: only what is within.
    best[best > reach[source] - slack] = np.inf
    distances[placed[near], np.asarray(bounded)[source]] = best


def _index_type(points: int) -> type:
    """Return the smallest integer type for a point index (an N x N table of them is kept)."""
    return np.int16 if points < 2 ** 15 else np.int32


def _through_hubs(distances: np.ndarray, hubs: list[int]) -> np.ndarray:
    """
    Join the pairs no field reached through their best hub, in place; return the hubs used.

    A hub's field covers the lattice: every point it can reach has a finite
    distance to it, so a pair left inf after this is in different components.
    """
    via = np.full(distances.shape, -1, dtype=_index_type(len(distances)))
    if not hubs or not np.isinf(distances).any():
        return via
    hub_rows = distances[hubs]  # shape: (H, n)
    hub_rows32 = hub_rows.astype(np.float32)
    hubs = np.asarray(hubs)
    # Row blocks keep the (H, rows, n) sums in cache; the hub is chosen in float32 (half the
    # memory traffic), its route's length summed in float64.
    rows = max(1, (16 << 20) // (4 * hubs.size * distances.shape[1]))
    for first in range(0, len(distances), rows):
        block = slice(first, first + rows)
        missing = np.isinf(distances[block])  # shape: (rows, n)
        if not missing.any():
            continue
        # shape: (H, rows, n), the route through each hub
        through = distances[block][:, hubs].T.astype(np.float32)[:, :, None] \
            + hub_rows32[:, None, :]
        best = through.argmin(0)  # shape: (rows, n)
        length = distances[block][np.arange(best.shape[0])[:, None], hubs[best]] \
            + hub_rows[best, np.arange(best.shape[1])[None, :]]
        distances[block] = np.where(missing, length, distances[block])
        via[block] = np.where(missing & np.isfinite(length), hubs[best], -1)
    return via


def joined_row(grid: DrivableGrid, joint: Joint, found: Geodesics) -> tuple[np.ndarray, ...]:
    """
    Return a new point's distances, hubs and straight joins to ``found``'s points.

    The new point replaces the first.  The rules of :func:`geodesics` for one
    point: the fields that reach it, a straight segment to near points, the best
    hub for the rest.
    """
    n = len(found.joints)
    row, via = np.full(n, np.inf), np.full(n, -1, dtype=_index_type(n))
    if not joint.reachable:
        return row, via, np.zeros(0, dtype=np.int64)
    positions = np.array([j.position if j.reachable else (np.inf, np.inf)
                          for j in found.joints])
    crow = np.hypot(*(positions - joint.position).T)  # shape: (n,)
    slack = JOIN_SLACK * grid.block * grid.resolution
    for j, field in enumerate(found.fields):
        if field is not None and (field.nodes is None or crow[j] <= field.reach + slack):
            row[j] = field.distance_to(joint)[0]
    near = np.flatnonzero((crow <= grid.straight_reach) & (crow < row))
    near = near[near != 0]  # the point it replaces
    free = near[grid.boxes_free(np.broadcast_to(joint.position, (near.size, 2)),
                                positions[near])] if near.size else near
    row[free] = crow[free]
    row[0] = 0.0
    hubs = [h for h in found.hubs if h != 0]
    missing = np.isinf(row)
    if hubs and missing.any():
        through = row[hubs][:, None] + found.distances[hubs]  # shape: (H, n)
        best = through.argmin(0)
        length = through[best, np.arange(n)]
        via = np.where(missing & np.isfinite(length), np.asarray(hubs)[best], -1).astype(via.dtype)
        row = np.where(missing, length, row)
    return row, via, free
