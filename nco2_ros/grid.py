"""
Drivable distances on an occupancy grid: the SOPCC graph of a robot that cannot cross tree rows.

Cell conventions are those of ``nav_msgs/OccupancyGrid``: ``occupancy[row, col]``
with row 0 at the origin (y up), values -1 (unknown) or 0..100 (occupancy in
percent); map files follow map_server's YAML + PGM format (trinary mode).  A cell
is blocked when its value is at least ``occupied_threshold``, when it is unknown
and ``unknown_is_free`` is off, or when its centre lies within ``robot_radius``
of a blocked cell (inflation) or, with ``outside_is_occupied``, of the map's edge.

Geodesics come from SciPy's Dijkstra over an 8-connected lattice of the cell
centres on every k-th row and column (``k = 1`` on small maps; large maps are
thinned so that the lattice has about ``LATTICE_NODES`` nodes, since every
distance field is one Dijkstra over it).  A lattice edge exists only when every
cell its segment passes through or touches at a corner is drivable, so no
route ever touches a blocked cell.  A point joins the lattice through straight
connectors to nearby lattice nodes whose segment's bounding box is free, and two
points less than ``SHORT_LEG`` apart are joined straight when their segment's
bounding box is free.  Every distance is the length of a route made of such
segments, so the planner's distances are what the robot drives along the
published route.  Against the geodesic of the full cell grid, the thinned
lattice's legs differ by at most 1.4 % on the test orchard (``test_grid.py``).

Points inside blocked cells snap to the nearest drivable cell within
``snap_tolerance``; points that cannot, and pairs in different connected
components, are reported as unreachable (infinite distance) with the reason,
never given a finite cost.

Shapes: H x W cells, L lattice nodes, M source points (sites and goal), n points.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
import hashlib
import heapq
import math
from pathlib import Path

import numba
import numpy as np
from PIL import Image
import scipy.ndimage
import scipy.sparse
import scipy.spatial
from scipy.sparse.csgraph import dijkstra
import yaml

from nco2_ros.problem import euclidean_distances, Problem, with_first_moved, with_first_row

LATTICE_NODES = 80_000  # target drivable lattice size on large maps
_CONNECTOR_REACH = 2  # lattice steps around a point that its connectors may reach
SHORT_LEG = 2.0  # meters: points this close are joined straight when nothing is in between
_JOIN_SLACK = 2 * _CONNECTOR_REACH  # lattice steps a point's connectors add to a route, at most
DENSE_FIELDS = 200  # up to this many sites, every site's field covers the whole lattice
CANDIDATES = 16  # beyond, each site's field reaches at least this many others (if it can)
HUBS = 8  # sites spread over the map that get whole fields too, with the goal
_DETOUR = 2.0  # a field first searches this many times the crow's way to its CANDIDATES-th
_FURTHER = 3.0  # and this much further when that reached fewer
_MAX_BOUNDED = 20_000  # bounded fields cached (~50 kB each on a 100 x 100 m map)


class MapError(ValueError):
    """The map cannot be used (the message says why)."""


@dataclass(frozen=True, eq=False)
class OccupancyMap:
    """An occupancy grid as ``nav_msgs/OccupancyGrid`` defines it (axis-aligned origin)."""

    occupancy: np.ndarray  # shape: (H, W), int8 in {-1, 0..100}
    resolution: float  # meters per cell
    origin: tuple[float, float]  # world position of the outer corner of cell (0, 0)
    frame_id: str = 'map'

    def __post_init__(self) -> None:
        occupancy = np.array(self.occupancy, copy=True)
        if occupancy.ndim != 2 or occupancy.size == 0:
            raise MapError(f'occupancy must be a non-empty (H, W) array, got {occupancy.shape}')
        if not np.issubdtype(occupancy.dtype, np.integer):
            raise MapError('occupancy values must be integers')
        if occupancy.min() < -1 or occupancy.max() > 100:
            raise MapError('occupancy values must be -1 (unknown) or 0..100')
        resolution = float(self.resolution)
        if not (math.isfinite(resolution) and resolution > 0.0):
            raise MapError(f'resolution must be finite and > 0, got {self.resolution!r}')
        origin = tuple(float(v) for v in self.origin)
        if len(origin) != 2 or not all(math.isfinite(v) for v in origin):
            raise MapError(f'origin must be two finite numbers, got {self.origin!r}')
        occupancy = occupancy.astype(np.int8)
        occupancy.setflags(write=False)
        object.__setattr__(self, 'occupancy', occupancy)
        object.__setattr__(self, 'resolution', resolution)
        object.__setattr__(self, 'origin', origin)

    @property
    def shape(self) -> tuple[int, int]:
        return self.occupancy.shape

    @cached_property
    def digest(self) -> str:
        """Return a hash of the map's content: equal for a map republished unchanged."""
        content = hashlib.blake2b(digest_size=16)
        content.update(np.array([*self.shape], dtype=np.int64).tobytes())
        content.update(self.occupancy.tobytes())
        content.update(np.array([self.resolution, *self.origin]).tobytes())
        content.update(self.frame_id.encode())
        return content.hexdigest()

    @classmethod
    def from_flat(cls, data, width: int, height: int, resolution: float,
                  origin: tuple[float, float], frame_id: str = 'map') -> OccupancyMap:
        """Build from an OccupancyGrid's row-major ``data`` (checked against width x height)."""
        values = np.asarray(data)
        if width <= 0 or height <= 0:
            raise MapError(f'map size must be positive, got {width} x {height}')
        if values.size != width * height:
            raise MapError(f'map data has {values.size} cells, width x height = '
                           f'{width} x {height} = {width * height}')
        return cls(values.reshape(height, width), resolution, origin, frame_id)

    @classmethod
    def load(cls, yaml_path: str | Path, frame_id: str = 'map') -> OccupancyMap:
        """Read a map_server map (YAML + image, trinary mode) as map_server would publish it."""
        yaml_path = Path(yaml_path)
        try:
            spec = yaml.safe_load(yaml_path.read_text())
        except yaml.YAMLError as error:
            raise MapError(f'{yaml_path}: not YAML: {error}') from None
        if not isinstance(spec, dict):
            raise MapError(f'{yaml_path}: expected a mapping of map_server keys')
        missing = {'image', 'resolution', 'origin'} - spec.keys()
        if missing:
            raise MapError(f'{yaml_path}: missing {", ".join(sorted(missing))}')
        mode = spec.get('mode', 'trinary')
        if mode != 'trinary':
            raise MapError(f'{yaml_path}: mode {mode!r} is not supported (only trinary)')
        origin = spec['origin']
        if not isinstance(origin, list) or len(origin) != 3:
            raise MapError(f'{yaml_path}: origin must be [x, y, yaw]')
        if float(origin[2]) != 0.0:
            raise MapError(f'{yaml_path}: rotated maps (origin yaw != 0) are not supported')
        image_path = yaml_path.parent / str(spec['image'])
        try:
            with Image.open(image_path) as image:
                pixels = np.asarray(image.convert('L'), dtype=np.float64)
        except OSError as error:
            raise MapError(f'{image_path}: cannot read the map image: {error}') from None
        # map_server: occupancy p = (255 - value) / 255, or value / 255 with negate.
        p = pixels / 255.0 if int(spec.get('negate', 0)) else (255.0 - pixels) / 255.0
        occupancy = np.full(p.shape, -1, dtype=np.int8)
        occupancy[p > float(spec.get('occupied_thresh', 0.65))] = 100
        occupancy[p < float(spec.get('free_thresh', 0.25))] = 0
        # The image's first row is the top of the map; the grid's row 0 is the bottom.
        return cls(occupancy[::-1], float(spec['resolution']),
                   (float(origin[0]), float(origin[1])), frame_id)

    def save(self, yaml_path: str | Path) -> Path:
        """Write the map as map_server reads it (``<name>.pgm`` beside the YAML)."""
        yaml_path = Path(yaml_path)
        yaml_path.parent.mkdir(parents=True, exist_ok=True)
        image_path = yaml_path.with_suffix('.pgm')
        pixels = np.full(self.shape, 205, dtype=np.uint8)  # map_saver's unknown grey
        pixels[self.occupancy == 0] = 254
        pixels[self.occupancy >= 65] = 0
        Image.fromarray(pixels[::-1]).save(image_path)
        spec = {'image': image_path.name, 'mode': 'trinary', 'resolution': self.resolution,
                'origin': [self.origin[0], self.origin[1], 0.0], 'negate': 0,
                'occupied_thresh': 0.65, 'free_thresh': 0.25}
        yaml_path.write_text(yaml.safe_dump(spec, sort_keys=False))
        return yaml_path


@dataclass(frozen=True)
class GridSettings:
    """How cells become drivable and how far points may snap."""

    occupied_threshold: int = 65  # cells at or above this occupancy (0..100) are obstacles
    unknown_is_free: bool = False
    robot_radius: float = 0.0  # meters: obstacles are inflated by this
    snap_tolerance: float = 0.5  # meters a point inside an obstacle may move to a free cell
    max_cells: int = 4_000_000  # larger maps are refused
    outside_is_occupied: bool = True  # beyond the map's edge is an obstacle for inflation

    def __post_init__(self) -> None:
        if not 1 <= self.occupied_threshold <= 100:
            raise MapError('occupied_threshold must be in [1, 100], got '
                           f'{self.occupied_threshold}')
        for name in ('robot_radius', 'snap_tolerance'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise MapError(f'{name} must be finite and >= 0, got {value!r}')
        if self.max_cells < 1:
            raise MapError(f'max_cells must be >= 1, got {self.max_cells}')


class DrivableGrid:
    """The inflated free space of a map and its search lattice."""

    def __init__(self, occupancy_map: OccupancyMap, settings: GridSettings = GridSettings()):
        height, width = occupancy_map.shape
        if height * width > settings.max_cells:
            raise MapError(f'map has {height * width} cells, more than max_map_cells = '
                           f'{settings.max_cells}')
        self.map = occupancy_map
        self.settings = settings
        self.resolution = occupancy_map.resolution
        self.origin = np.array(occupancy_map.origin)
        values = occupancy_map.occupancy
        obstacle = values >= settings.occupied_threshold
        if not settings.unknown_is_free:
            obstacle |= values < 0
        if obstacle.all():
            raise MapError('every cell of the map is occupied (or unknown)')
        if settings.robot_radius > 0.0 and obstacle.any():
            # Distance from each cell centre to the nearest obstacle cell centre, in meters.
            clearance = scipy.ndimage.distance_transform_edt(~obstacle) * self.resolution
            self.free = clearance > settings.robot_radius
        else:
            self.free = ~obstacle  # shape: (H, W)
        if settings.outside_is_occupied and settings.robot_radius > 0.0:
            # As in Nav2, where a footprint off the costmap is lethal: the robot's disc stays
            # on the map, so a centre's distance to the map's edge must exceed robot_radius.
            inside = [np.minimum(np.arange(size) + 0.5, size - 0.5 - np.arange(size))
                      * self.resolution > settings.robot_radius for size in (height, width)]
            self.free &= inside[0][:, None] & inside[1][None, :]
        if not self.free.any():
            raise MapError(f'no cell is drivable after inflation by robot_radius = '
                           f'{settings.robot_radius} m')
        # For each cell, the nearest drivable cell (for snapping points out of obstacles).
        _, self._nearest = scipy.ndimage.distance_transform_edt(~self.free, return_indices=True)
        # Blocked cells summed over every box from the origin: any box checked in O(1).
        self._blocked = np.zeros((height + 1, width + 1), dtype=np.int64)
        self._blocked[1:, 1:] = np.cumsum(np.cumsum(~self.free, axis=0), axis=1)
        self.block = max(1, math.ceil(math.sqrt(self.free.sum() / LATTICE_NODES)))
        self._build_lattice()

    def _build_lattice(self) -> None:
        k = self.block
        free = self.free
        height, width = free.shape
        # Lattice nodes: the drivable cells on every k-th row and column (their centres).
        nodes = free[::k, ::k]  # shape: (R, C)
        rows, cols = nodes.shape
        self.node_of = np.full(nodes.shape, -1, dtype=np.int64)
        self.node_of[nodes] = np.arange(int(nodes.sum()))
        self.num_nodes = int(nodes.sum())
        node_rows, node_cols = np.nonzero(nodes)
        self.node_xy = self.origin + (np.stack([node_cols, node_rows], 1) * k + 0.5) \
            * self.resolution  # shape: (L, 2)
        tails, heads, lengths = [], [], []
        for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
            r, c = node_rows, node_cols
            inside = (r + dr < rows) & (c + dc >= 0) & (c + dc < cols)
            r, c = r[inside], c[inside]
            ok = nodes[r + dr, c + dc]
            # Every cell the segment between the two centres passes through, or touches at
            # a corner (no corner cutting), must be drivable.
            for i in range(k + 1):
                ok &= free[r * k + dr * i, c * k + dc * i]
                if dr and dc and i < k:
                    ok &= (free[r * k + i + 1, c * k + dc * i]
                           & free[r * k + i, c * k + dc * (i + 1)])
            r, c = r[ok], c[ok]
            tails.append(self.node_of[r, c])
            heads.append(self.node_of[r + dr, c + dc])
            lengths.append(np.full(r.size, k * self.resolution * (math.sqrt(2.0) if dr and dc
                                                                  else 1.0)))
        self._lattice_edges = (np.concatenate(tails), np.concatenate(heads),
                               np.concatenate(lengths))

    @cached_property
    def _lattice(self) -> scipy.sparse.csr_matrix:
        """Return the lattice as an undirected graph: shape (L, L)."""
        tails, heads, lengths = self._lattice_edges
        return scipy.sparse.csr_matrix(
            (np.concatenate([lengths, lengths]),
             (np.concatenate([tails, heads]), np.concatenate([heads, tails]))),
            shape=(self.num_nodes, self.num_nodes))

    def cell_of(self, point) -> tuple[int, int] | None:
        """Grid cell (row, col) containing a world point, or None outside the map."""
        col, row = np.floor((np.asarray(point[:2], dtype=np.float64) - self.origin)
                            / self.resolution).astype(int)
        height, width = self.free.shape
        if not (0 <= row < height and 0 <= col < width):
            return None
        return int(row), int(col)

    def cell_centre(self, cell: tuple[int, int]) -> np.ndarray:
        return self.origin + (np.array([cell[1], cell[0]]) + 0.5) * self.resolution

    def snap(self, point) -> tuple[np.ndarray | None, str]:
        """
        Return the drivable position for a point and what was done.

        A point in a drivable cell stays; one in a blocked cell moves to the
        centre of the nearest drivable cell if that is within ``snap_tolerance``.
        Returns ``(None, reason)`` when the point cannot be placed.
        """
        cell = self.cell_of(point)
        if cell is None:
            return None, 'outside the map'
        xy = np.asarray(point[:2], dtype=np.float64)
        if self.free[cell]:
            return xy, ''
        nearest = (int(self._nearest[0][cell]), int(self._nearest[1][cell]))
        moved = self.cell_centre(nearest)
        distance = float(np.hypot(*(moved - xy)))
        if distance > self.settings.snap_tolerance:
            return None, (f'inside an obstacle, {distance:.2f} m from the nearest drivable cell '
                          f'(snap_tolerance {self.settings.snap_tolerance:g} m)')
        return moved, f'snapped {distance:.2f} m out of an obstacle'

    @property
    def straight_reach(self) -> float:
        """Meters within which two points are joined straight when nothing is in between."""
        return max(SHORT_LEG, 2 * _CONNECTOR_REACH * self.block * self.resolution)

    def box_free(self, a: np.ndarray, b: np.ndarray) -> bool:
        """Whether every cell the axis-aligned box of segment a-b touches is drivable."""
        return bool(self.boxes_free(np.asarray(a)[None], np.asarray(b)[None])[0])

    def boxes_free(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """:meth:`box_free` of many segments ``a[i]-b[i]``: shapes (K, 2) -> (K,)."""
        low = np.floor((np.minimum(a, b) - self.origin) / self.resolution).astype(np.int64)
        high = np.floor((np.maximum(a, b) - self.origin) / self.resolution).astype(np.int64) + 1
        height, width = self.free.shape
        inside = (low.min(1) >= 0) & (high[:, 0] <= width) & (high[:, 1] <= height)
        low, high = (np.clip(corner, 0, [width, height]) for corner in (low, high))
        s = self._blocked
        blocked = (s[high[:, 1], high[:, 0]] - s[low[:, 1], high[:, 0]]
                   - s[high[:, 1], low[:, 0]] + s[low[:, 1], low[:, 0]])
        return inside & (blocked == 0)

    def join(self, point) -> Joint:
        """Place a point on the drivable grid and find its connectors to the lattice."""
        return self.join_many([point])[0]

    def join_many(self, points) -> list[Joint]:
        """
        Place points on the drivable grid and find their connectors, all at once.

        A point's connectors are the lattice nodes within ``_CONNECTOR_REACH``
        steps it reaches by a straight segment whose bounding box is free.
        """
        snapped = [self.snap(point) for point in points]
        placed = [i for i, (position, _) in enumerate(snapped) if position is not None]
        joints = [Joint(None, np.zeros(0, np.int64), np.zeros(0), note)
                  for _, note in snapped]
        if not placed:
            return joints
        xy = np.array([snapped[i][0] for i in placed])  # shape: (P, 2)
        col, row = np.floor((xy - self.origin) / (self.block * self.resolution)).astype(int).T
        rows, cols = self.node_of.shape
        # The window of lattice nodes around each point, row by row: shape (P, W).
        steps = np.arange(-_CONNECTOR_REACH + 1, _CONNECTOR_REACH + 1)
        near_rows = row[:, None] + np.repeat(steps, steps.size)[None, :]
        near_cols = col[:, None] + np.tile(steps, steps.size)[None, :]
        inside = (near_rows >= 0) & (near_rows < rows) & (near_cols >= 0) & (near_cols < cols)
        nodes = np.where(inside, self.node_of[near_rows.clip(0, rows - 1),
                                              near_cols.clip(0, cols - 1)], -1)
        owner, slot = np.nonzero(nodes >= 0)
        nodes = nodes[owner, slot]
        free = self.boxes_free(xy[owner], self.node_xy[nodes])
        owner, nodes = owner[free], nodes[free]
        lengths = np.hypot(*(self.node_xy[nodes] - xy[owner]).T)
        cuts = np.cumsum(np.bincount(owner, minlength=len(placed)))[:-1]
        for i, mine, length in zip(placed, np.split(nodes, cuts), np.split(lengths, cuts)):
            note = snapped[i][1]
            if mine.size == 0:
                note = (note + '; ' if note else '') + 'no free straight way onto the lattice'
            joints[i] = Joint(snapped[i][0], mine, length, note)
        return joints

    def fields(self, joints: list[Joint], reach: np.ndarray | None = None
               ) -> list[SourceField | None]:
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
            lattice_tails, lattice_heads, lattice_lengths = self._lattice_edges
            sizes = [joints[m].nodes.size for m in whole]
            tails = [lattice_tails, lattice_heads,
                     np.repeat(self.num_nodes + np.arange(len(whole)), sizes)]
            heads = [lattice_heads, lattice_tails, *(joints[m].nodes for m in whole)]
            lengths = [lattice_lengths, lattice_lengths, *(joints[m].lengths for m in whole)]
            size = self.num_nodes + len(whole)
            graph = scipy.sparse.csr_matrix(
                (np.concatenate(lengths), (np.concatenate(tails), np.concatenate(heads))),
                shape=(size, size))
            # SciPy's rows are dense (B, L + M): a batch is kept to ~64 MB.
            batch = max(1, (64 << 20) // (12 * size))
            for first in range(0, len(whole), batch):
                offsets = np.arange(first, min(first + batch, len(whole)))
                distance, predecessor = dijkstra(graph, directed=True,
                                                 indices=self.num_nodes + offsets,
                                                 return_predecessors=True)
                for row, offset in enumerate(offsets):
                    previous = predecessor[row, :self.num_nodes].astype(np.int32)
                    previous[previous >= self.num_nodes] = _FROM_SOURCE
                    fields[whole[offset]] = SourceField(
                        joints[whole[offset]].position, distance[row, :self.num_nodes],
                        previous)
        # A bounded search settles a few hundred nodes: a dense row per source would cost
        # more than the search (SciPy's limit still fills all L), so these run here.
        lattice = self._lattice
        scratch = np.full(self.num_nodes, np.inf)
        for m in placed:
            if math.isinf(reach[m]):
                continue
            nodes, lengths, previous = _bounded_search(
                lattice.indptr, lattice.indices, lattice.data, joints[m].nodes,
                joints[m].lengths, float(reach[m]), scratch)
            fields[m] = SourceField(joints[m].position, lengths, previous, nodes,
                                    float(reach[m]))
        return fields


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
class Joint:
    """A point placed on the drivable grid: its position and straight connectors to the lattice."""

    position: np.ndarray | None  # drivable position (None: cannot be placed)
    nodes: np.ndarray  # shape: (c,), lattice nodes it connects to
    lengths: np.ndarray  # shape: (c,), connector lengths in meters
    note: str  # '' or what snapping did / why it cannot be placed

    @property
    def reachable(self) -> bool:
        return self.position is not None and self.nodes.size > 0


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
        row, _, _ = _joined_row(self.grid, self.grid.join(point), self)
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
        fields = grid.fields(joints)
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
    slack = _JOIN_SLACK * grid.block * grid.resolution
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


def _joined_row(grid: DrivableGrid, joint: Joint, found: Geodesics) -> tuple[np.ndarray, ...]:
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
    slack = _JOIN_SLACK * grid.block * grid.resolution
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


class GeodesicCache:
    """
    The drivable grid of the latest map and the distance field of every point seen.

    A map of new content (its ``digest``) or new grid settings rebuild the grid
    and drop the fields, while the same map republished as a new message keeps
    them; a new site costs one field; a robot that moved costs none (it is
    joined to the fields of the sites and the goal by lookups).  Without a map,
    :meth:`straight` keeps the last straight-line matrix the same way.
    """

    def __init__(self, max_fields: int = 500):  # ~1 MB a field at LATTICE_NODES
        self.max_fields = max_fields
        self._key: tuple | None = None
        self._grid: DrivableGrid | None = None
        self._fields: dict[tuple[float, float], tuple[Joint, SourceField | None]] = {}
        self._bounded: dict[tuple[float, float], tuple[Joint, SourceField | None]] = {}
        self._last: tuple | None = None  # grid, keys and geodesics of the last bounded call
        self._without_start: frozenset = frozenset()  # its straight pairs but the robot's
        self.computed = 0  # fields computed so far (for tests and benchmarks)
        self._straight: tuple[np.ndarray, np.ndarray] | None = None  # points, distances

    def straight(self, points: np.ndarray) -> np.ndarray:
        """
        Return the straight-line distances of ``points`` (the robot first).

        When only the robot moved since the last call, its row is all that is
        computed (at 2,000 sites: 3 ms for a copy against 15-40 ms for every pair).
        """
        if self._straight is not None:
            known, distances = self._straight
            if known.shape == points.shape and np.array_equal(known[1:], points[1:]):
                if not np.array_equal(known[0], points[0]):
                    distances = with_first_moved(distances, points)
                    self._straight = (points.copy(), distances)
                return distances
        distances = euclidean_distances(points)
        self._straight = (points.copy(), distances)
        return distances

    def grid(self, occupancy_map: OccupancyMap, settings: GridSettings) -> DrivableGrid:
        key = (occupancy_map.digest, settings)
        if key != self._key:
            self._key, self._grid, self._fields, self._bounded = None, None, {}, {}
            self._last = None
            self._grid = DrivableGrid(occupancy_map, settings)
            self._key = key
        return self._grid

    def geodesics(self, grid: DrivableGrid, start, targets) -> Geodesics:
        """
        Distances between ``start`` (no field) and ``targets`` (cached fields).

        Up to ``DENSE_FIELDS`` targets every field covers the lattice: the
        geodesic of every pair.  Beyond, the goal (the last target) and ``HUBS``
        sites spread over the map get such fields, and every other site a field
        that reaches about its ``CANDIDATES`` nearest (:class:`Geodesics`).
        """
        points = np.asarray([start[:2], *(target[:2] for target in targets)], dtype=np.float64)
        keys = [(float(x), float(y)) for x, y in points[1:]]
        last = self._last
        if len(keys) > DENSE_FIELDS and last is not None and last[0] is grid \
                and last[1] == keys:
            return self._robot_moved(grid, last[2], points[0])
        if len(keys) <= DENSE_FIELDS:
            cached = self._full(grid, keys)
            return geodesics(grid, points, [None] + [field for _, field in cached],
                             [grid.join(points[0])] + [joint for joint, _ in cached])
        hubs = set(_spread(points[1:], HUBS, first=len(keys) - 1))
        reach = _reach(points[1:], CANDIDATES) + grid.straight_reach
        for attempt in range(2):
            full = dict(zip(sorted(hubs), self._full(grid, [keys[h] for h in sorted(hubs)])))
            bounded = self._within(grid, keys, reach, hubs)
            cached = [full[i] if i in hubs else bounded[i] for i in range(len(keys))]
            found = geodesics(grid, points, [None] + [field for _, field in cached],
                              [grid.join(points[0])] + [joint for joint, _ in cached])
            # Sites that reached fewer than CANDIDATES others search again, further.
            joined = found.via if found.via is not None else np.full(found.distances.shape, -1)
            reached = (np.isfinite(found.distances) & (joined < 0)).sum(1)[1:] - 1
            short = [i for i in range(len(keys)) if i not in hubs and reached[i] < CANDIDATES
                     and cached[i][1] is not None]
            if attempt or not short:
                self._last = (grid, keys, found)
                self._without_start = frozenset(pair for pair in found.direct if 0 not in pair)
                return found
            reach[short] *= _FURTHER

    def _robot_moved(self, grid: DrivableGrid, found: Geodesics, start) -> Geodesics:
        """Return ``found`` with the robot at ``start``: its row is all that changes."""
        joint = grid.join(start)
        row, via_row, straight = _joined_row(grid, joint, found)
        via = found.via.copy()
        via[0, :] = via[:, 0] = via_row
        direct = self._without_start | {(0, int(j)) for j in straight} \
            | {(int(j), 0) for j in straight}
        return Geodesics(grid, [joint, *found.joints[1:]], found.fields,
                         with_first_row(found.distances, row), direct, via)

    def _full(self, grid: DrivableGrid, keys: list) -> list[tuple[Joint, SourceField | None]]:
        missing = list(dict.fromkeys(key for key in keys if key not in self._fields))
        if len(self._fields) + len(missing) > self.max_fields:
            self._fields, missing = {}, list(dict.fromkeys(keys))
        joints = grid.join_many(missing)
        for key, joint, field in zip(missing, joints, grid.fields(joints)):
            self._fields[key] = (joint, field)
        self.computed += len(missing)
        return [self._fields[key] for key in keys]

    def _within(self, grid: DrivableGrid, keys: list, reach: np.ndarray, skip: set
                ) -> dict[int, tuple[Joint, SourceField | None]]:
        """Return bounded fields of ``keys`` (but ``skip``) reaching ``reach`` at least."""
        def enough(i: int) -> bool:
            joint, field = self._bounded.get(keys[i], (None, None))
            return joint is not None and (field is None or field.reach >= reach[i])

        missing = [i for i in range(len(keys)) if i not in skip and not enough(i)]
        if len(self._bounded) + len(missing) > _MAX_BOUNDED:
            self._bounded = {}
            missing = [i for i in range(len(keys)) if i not in skip]
        fresh = iter(grid.join_many([keys[i] for i in missing if keys[i] not in self._bounded]))
        joints = [self._bounded[keys[i]][0] if keys[i] in self._bounded else next(fresh)
                  for i in missing]
        for i, joint, field in zip(missing, joints, grid.fields(joints, reach[missing])):
            self._bounded[keys[i]] = (joint, field)
        self.computed += len(missing)
        return {i: self._bounded[keys[i]] for i in range(len(keys)) if i not in skip}


def _spread(points: np.ndarray, count: int, first: int) -> list[int]:
    """Return ``first`` and ``count`` more points, each the farthest from those before."""
    chosen = [first]
    nearest = np.hypot(*(points - points[first]).T)  # shape: (n,), to the chosen so far
    for _ in range(min(count, len(points) - 1)):
        chosen.append(int(nearest.argmax()))
        nearest = np.minimum(nearest, np.hypot(*(points - points[chosen[-1]]).T))
    return chosen


def _reach(points: np.ndarray, neighbours: int) -> np.ndarray:
    """Return how far each point's field searches: a detour's worth past its neighbours."""
    k = min(neighbours + 1, len(points))
    crow, _ = scipy.spatial.cKDTree(points).query(points, k)
    return _DETOUR * crow.reshape(len(points), -1)[:, -1]


def simplify(polyline: np.ndarray) -> np.ndarray:
    """Drop repeated points and vertices where the route goes straight on (same length)."""
    if len(polyline) <= 2:
        return polyline
    moved = np.any(np.diff(polyline, axis=0) != 0.0, axis=1)
    polyline = polyline[np.concatenate([[True], moved])]
    if len(polyline) <= 2:
        return polyline
    steps = np.diff(polyline, axis=0)
    before, after = steps[:-1], steps[1:]
    cross = before[:, 0] * after[:, 1] - before[:, 1] * after[:, 0]
    scale = np.hypot(*before.T) * np.hypot(*after.T)
    turns = (np.abs(cross) > 1e-9 * scale) | ((before * after).sum(1) <= 0.0)
    return polyline[np.concatenate([[True], turns, [True]])]


def densify(polyline: np.ndarray, spacing: float) -> np.ndarray:
    """Insert points along each segment so that none is longer than ``spacing``."""
    pieces = [polyline[:1]]
    for a, b in zip(polyline[:-1], polyline[1:]):
        count = max(1, math.ceil(float(np.hypot(*(b - a))) / spacing))
        pieces.append(a + (b - a) * (np.arange(1, count + 1) / count)[:, None])
    return np.vstack(pieces)


def polyline_length(polyline: np.ndarray) -> float:
    """Length of a polyline ``(k, 2)`` in meters."""
    return float(np.hypot(*np.diff(polyline, axis=0).T).sum()) if len(polyline) > 1 else 0.0


@dataclass(frozen=True)
class Moved:
    """A point the map moved: snapped out of an obstacle to drivable space."""

    index: int  # the point, as given to map_instance
    source: tuple[float, float]  # where it was given
    position: tuple[float, float]  # where the robot goes instead
    distance: float  # meters between the two


@dataclass(frozen=True, eq=False)
class MapInstance:
    """A SOPCC instance on drivable distances, with the points the map moved or leaves out."""

    problem: Problem
    points: np.ndarray  # shape: (n, 2), the points as given (before snapping)
    vertices: list[int]  # the point each problem vertex stands for
    unreachable: list[int]  # points with no drivable way from the start or on to the goal
    geodesics: Geodesics
    reasons: dict[int, str]  # why, for each point in unreachable
    moved: list[Moved]  # the points of vertices that were snapped, by index

    def route(self, path) -> np.ndarray:
        """Return the drivable polyline of a problem path: shape (k, 2)."""
        legs = [self.geodesics.route(self.vertices[a], self.vertices[b])
                for a, b in zip(path[:-1], path[1:])]
        return np.vstack([legs[0][:1], *(leg[1:] for leg in legs)])


def map_instance(grid: DrivableGrid, points, rewards, start: int, goal: int, budget, p_f: float,
                 cost_model=None, found: Geodesics | None = None,
                 names: tuple[str, str] = ('start', 'goal')) -> MapInstance:
    """
    Build the SOPCC instance of points on a map (MapError if start or goal cannot be used).

    Points the map makes unreachable (cannot be placed, or no drivable way from
    the start or on to the goal) are left out and listed with the reason, never
    given a finite cost; points it snapped out of obstacles are listed in ``moved``.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    found = found if found is not None else geodesics(grid, points)
    distances = found.distances
    for label, index in zip(names, (start, goal)):
        if not found.joints[index].reachable:
            raise MapError(f'the {label} cannot be placed on the map: {found.joints[index].note}')
    if not math.isfinite(distances[start, goal]):
        raise MapError(f'the {names[1]} is not reachable from the {names[0]} on the map')
    ends = {start, goal}
    others = [v for v in range(len(distances)) if v not in ends]
    usable = np.isfinite(distances[start]) & np.isfinite(distances[:, goal])
    kept = [v for v in others if usable[v]]
    vertices = [start, *kept] + ([] if goal == start else [goal])
    unreachable = [v for v in others if not usable[v]]
    reasons = {}
    for v in unreachable:
        if not found.joints[v].reachable:
            reasons[v] = found.joints[v].note
        elif not math.isfinite(distances[start, v]):
            reasons[v] = f'no drivable way from the {names[0]}'
        else:
            reasons[v] = f'no drivable way on to the {names[1]}'
    moved = []
    chosen = sorted(set(vertices))
    positions = np.array([found.joints[v].position for v in chosen])  # shape: (V, 2)
    for k in np.flatnonzero(np.any(positions != points[chosen], axis=1)):
        v, position = chosen[k], positions[k]
        moved.append(Moved(v, (float(points[v, 0]), float(points[v, 1])),
                           (float(position[0]), float(position[1])),
                           float(np.hypot(*(position - points[v])))))
    rewards = np.asarray(rewards, dtype=np.float64)[vertices]
    # Every point kept, in order (a loop keeps its start once): the matrix as it is.
    every = vertices == list(range(len(distances)))
    problem = Problem(distances if every else distances[np.ix_(vertices, vertices)], rewards, 0,
                      0 if goal == start else len(vertices) - 1, budget, p_f,
                      **({} if cost_model is None else {'cost_model': cost_model}))
    return MapInstance(problem, points, vertices, unreachable, found, reasons, moved)
