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
import math
from pathlib import Path

import numpy as np
from PIL import Image
import scipy.ndimage
import scipy.sparse
from scipy.sparse.csgraph import dijkstra
import yaml

from nco2_ros.problem import euclidean_distances, Problem, with_first_moved

LATTICE_NODES = 80_000  # target drivable lattice size on large maps
_CONNECTOR_REACH = 2  # lattice steps around a point that its connectors may reach
SHORT_LEG = 2.0  # meters: points this close are joined straight when nothing is in between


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

    def connectors(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lattice nodes a drivable point joins by a free straight segment, and their lengths."""
        k = self.block
        col, row = np.floor((xy - self.origin) / (k * self.resolution)).astype(int)
        rows, cols = self.node_of.shape
        r0, r1 = max(row - _CONNECTOR_REACH + 1, 0), min(row + _CONNECTOR_REACH + 1, rows)
        c0, c1 = max(col - _CONNECTOR_REACH + 1, 0), min(col + _CONNECTOR_REACH + 1, cols)
        nodes, lengths = [], []
        for node in self.node_of[r0:r1, c0:c1].ravel():
            if node >= 0 and self.box_free(xy, self.node_xy[node]):
                nodes.append(node)
                lengths.append(float(np.hypot(*(self.node_xy[node] - xy))))
        return np.array(nodes, dtype=np.int64), np.array(lengths)

    @property
    def straight_reach(self) -> float:
        """Meters within which two points are joined straight when nothing is in between."""
        return max(SHORT_LEG, 2 * _CONNECTOR_REACH * self.block * self.resolution)

    def box_free(self, a: np.ndarray, b: np.ndarray) -> bool:
        """Whether every cell the axis-aligned box of segment a-b touches is drivable."""
        low = np.floor((np.minimum(a, b) - self.origin) / self.resolution).astype(int)
        high = np.floor((np.maximum(a, b) - self.origin) / self.resolution).astype(int)
        height, width = self.free.shape
        if low.min() < 0 or high[0] >= width or high[1] >= height:
            return False
        return bool(self.free[low[1]:high[1] + 1, low[0]:high[0] + 1].all())

    def join(self, point) -> Joint:
        """Place a point on the drivable grid and find its connectors to the lattice."""
        snapped, note = self.snap(point)
        if snapped is None:
            return Joint(None, np.zeros(0, np.int64), np.zeros(0), note)
        nodes, lengths = self.connectors(snapped)
        if nodes.size == 0:
            note = (note + '; ' if note else '') + 'no free straight way onto the lattice'
        return Joint(snapped, nodes, lengths, note)

    def fields(self, joints: list[Joint]) -> list[SourceField | None]:
        """
        One distance field per joined point (None where it cannot be placed).

        Each source is an extra node with edges *out* onto the lattice only, so no
        search passes through another source and each field depends on its own
        point alone (the node caches them per site).  One batched Dijkstra.
        """
        placed = [m for m, joint in enumerate(joints) if joint.reachable]
        fields: list[SourceField | None] = [None] * len(joints)
        if not placed:
            return fields
        lattice_tails, lattice_heads, lattice_lengths = self._lattice_edges
        tails = [lattice_tails, lattice_heads]
        heads = [lattice_heads, lattice_tails]
        lengths = [lattice_lengths, lattice_lengths]
        for offset, m in enumerate(placed):
            tails.append(np.full(joints[m].nodes.size, self.num_nodes + offset))
            heads.append(joints[m].nodes)
            lengths.append(joints[m].lengths)
        size = self.num_nodes + len(placed)
        graph = scipy.sparse.csr_matrix(
            (np.concatenate(lengths), (np.concatenate(tails), np.concatenate(heads))),
            shape=(size, size))
        distance, predecessor = dijkstra(graph, directed=True,
                                         indices=self.num_nodes + np.arange(len(placed)),
                                         return_predecessors=True)
        for offset, m in enumerate(placed):
            row = predecessor[offset, :self.num_nodes].astype(np.int32)
            row[row >= self.num_nodes] = _FROM_SOURCE
            fields[m] = SourceField(joints[m].position, distance[offset, :self.num_nodes], row)
        return fields


_FROM_SOURCE = -1  # predecessor of the lattice nodes a source connects to directly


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
    """Geodesic distances from one source point to every lattice node."""

    position: np.ndarray  # drivable position of the source
    distance: np.ndarray  # shape: (L,), inf where unreachable
    predecessor: np.ndarray  # shape: (L,), previous node towards the source (-1: the source)

    def distance_to(self, joint: Joint) -> tuple[float, int]:
        """Geodesic distance to a joined point and the lattice node the route enters it from."""
        if not joint.reachable:
            return math.inf, -1
        via = self.distance[joint.nodes] + joint.lengths
        best = int(via.argmin())
        return float(via[best]), int(joint.nodes[best])

    def route_from(self, joint: Joint, grid: DrivableGrid) -> np.ndarray:
        """Simplified polyline from the joined point to this source: shape (k, 2)."""
        distance, node = self.distance_to(joint)
        if not math.isfinite(distance):
            raise ValueError('the source is unreachable from this point')
        chain = [joint.position]
        while node != _FROM_SOURCE:
            chain.append(grid.node_xy[node])
            node = int(self.predecessor[node])
        chain.append(self.position)
        return simplify(np.array(chain))


@dataclass(frozen=True, eq=False)
class Geodesics:
    """Drivable distances between points and the routes between them."""

    grid: DrivableGrid
    joints: list[Joint]
    fields: list[SourceField | None]  # one per point, or None where only routes *from* it matter
    distances: np.ndarray  # shape: (n, n), inf where unreachable
    direct: frozenset[tuple[int, int]] = frozenset()  # pairs joined by one straight segment

    def distance_from(self, point, b: int) -> float:
        """
        Drivable distance from a new point to point ``b`` (which must have a field).

        The same rules as :func:`geodesics`: through the lattice, or straight when
        the two are near and nothing is in between; inf if it cannot be placed.
        """
        joint = self.grid.join(point)
        if not joint.reachable or self.fields[b] is None:
            return math.inf
        distance, _ = self.fields[b].distance_to(joint)
        target = self.joints[b].position
        straight = float(np.hypot(*(target - joint.position)))
        if (straight < distance and straight <= self.grid.straight_reach
                and self.grid.box_free(joint.position, target)):
            return straight
        return distance

    def route(self, a: int, b: int) -> np.ndarray:
        """Simplified polyline from point ``a`` to point ``b`` (b must have a field)."""
        if a == b:
            return np.array([self.joints[a].position])
        if (a, b) in self.direct:
            return np.array([self.joints[a].position, self.joints[b].position])
        return self.fields[b].route_from(self.joints[a], self.grid)


def geodesics(grid: DrivableGrid, points, fields: list[SourceField | None] | None = None,
              joints: list[Joint] | None = None) -> Geodesics:
    """
    Pairwise drivable distances between points.

    ``fields`` (one per point, None where a point needs none, e.g. the robot:
    routes only start there) may come from a cache; without them all are
    computed.  Entry ``[i, j]`` is the route length from ``i`` to ``j`` measured by
    the field of ``j`` (or of ``i``); inf where neither reaches.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    joints = joints if joints is not None else [grid.join(point) for point in points]
    if fields is None:
        fields = grid.fields(joints)
    n = len(points)
    distances = np.full((n, n), np.inf)
    placed = [i for i, joint in enumerate(joints) if joint.reachable]
    if placed:
        # All connectors of all placed points in one array, cut per point by reduceat.
        nodes = np.concatenate([joints[i].nodes for i in placed])
        lengths = np.concatenate([joints[i].lengths for i in placed])
        cuts = np.cumsum([0] + [joints[i].nodes.size for i in placed[:-1]])
        for j, field in enumerate(fields):
            if field is not None:
                distances[placed, j] = np.minimum.reduceat(field.distance[nodes] + lengths, cuts)
    distances = np.fmin(distances, distances.T)  # the lattice is undirected
    # Near points see each other: a free straight segment beats the lattice's detour via
    # block centres, which matters on short legs.
    reach = grid.straight_reach
    direct = set()
    positions = np.array([joint.position if joint.reachable else (np.nan, np.nan)
                          for joint in joints])  # shape: (n, 2)
    straight = np.hypot(*(positions[:, None, :] - positions[None, :, :]).transpose(2, 0, 1))
    with np.errstate(invalid='ignore'):
        near = np.triu((straight <= reach) & (straight < distances), 1)
    for i, j in zip(*np.nonzero(near)):
        if grid.box_free(positions[i], positions[j]):
            distances[i, j] = distances[j, i] = straight[i, j]
            direct |= {(int(i), int(j)), (int(j), int(i))}
    np.fill_diagonal(distances, [0.0 if joint.reachable else np.inf for joint in joints])
    return Geodesics(grid, joints, fields, distances, frozenset(direct))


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
            self._key, self._grid, self._fields = None, None, {}
            self._grid = DrivableGrid(occupancy_map, settings)
            self._key = key
        return self._grid

    def geodesics(self, grid: DrivableGrid, start, targets) -> Geodesics:
        """Distances between ``start`` (no field) and ``targets`` (cached fields)."""
        points = np.asarray([start[:2], *(target[:2] for target in targets)], dtype=np.float64)
        keys = [(float(x), float(y)) for x, y in points[1:]]
        missing = list(dict.fromkeys(key for key in keys if key not in self._fields))
        if len(self._fields) + len(missing) > self.max_fields:
            self._fields, missing = {}, list(dict.fromkeys(keys))
        joints = [grid.join(key) for key in missing]
        for key, joint, field in zip(missing, joints, grid.fields(joints)):
            self._fields[key] = (joint, field)
        self.computed += len(missing)
        cached = [self._fields[key] for key in keys]
        return geodesics(grid, points, [None] + [field for _, field in cached],
                         [grid.join(points[0])] + [joint for joint, _ in cached])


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
    others = [v for v in range(len(distances)) if v not in (start, goal)]
    kept = [v for v in others if math.isfinite(distances[start, v])
            and math.isfinite(distances[v, goal])]
    vertices = [start, *kept] + ([] if goal == start else [goal])
    unreachable = [v for v in others if v not in kept]
    reasons = {}
    for v in unreachable:
        if not found.joints[v].reachable:
            reasons[v] = found.joints[v].note
        elif not math.isfinite(distances[start, v]):
            reasons[v] = f'no drivable way from the {names[0]}'
        else:
            reasons[v] = f'no drivable way on to the {names[1]}'
    moved = []
    for v in sorted(set(vertices)):
        position = found.joints[v].position
        if not np.array_equal(position, points[v]):
            moved.append(Moved(v, (float(points[v, 0]), float(points[v, 1])),
                               (float(position[0]), float(position[1])),
                               float(np.hypot(*(position - points[v])))))
    rewards = np.asarray(rewards, dtype=np.float64)[vertices]
    problem = Problem(distances[np.ix_(vertices, vertices)], rewards, 0,
                      0 if goal == start else len(vertices) - 1, budget, p_f,
                      **({} if cost_model is None else {'cost_model': cost_model}))
    return MapInstance(problem, points, vertices, unreachable, found, reasons, moved)
