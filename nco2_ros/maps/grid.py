"""
The drivable grid of an occupancy map: its inflated free space and its search lattice.

A cell is blocked when its value is at least ``occupied_threshold``, when it is
unknown and ``unknown_is_free`` is off, or when its centre lies within
``robot_radius`` of a blocked cell (inflation) or, with ``outside_is_occupied``,
of the map's edge.

The lattice is 8-connected over the cell centres on every k-th row and column
(``k = 1`` on small maps; large maps are thinned so that the lattice has about
``LATTICE_NODES`` nodes, since every distance field is one Dijkstra over it).  A
lattice edge exists only when every cell its segment passes through or touches
at a corner is drivable, so no route ever touches a blocked cell.  A point joins
the lattice through straight connectors to nearby lattice nodes whose segment's
bounding box is free, and two points less than ``SHORT_LEG`` apart are joined
straight when their segment's bounding box is free.

Points inside blocked cells snap to the nearest drivable cell within
``snap_tolerance``; points that cannot are reported with the reason.

Shapes: H x W cells, L lattice nodes.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
import math

import numpy as np
import scipy.ndimage
import scipy.sparse

from nco2_ros.core.choices import MAX_MAP_CELLS
from nco2_ros.maps.occupancy import MapError, OccupancyMap

LATTICE_NODES = 80_000  # target drivable lattice size on large maps
_CONNECTOR_REACH = 2  # lattice steps around a point that its connectors may reach
SHORT_LEG = 2.0  # meters: points this close are joined straight when nothing is in between
JOIN_SLACK = 2 * _CONNECTOR_REACH  # lattice steps a point's connectors add to a route, at most


@dataclass(frozen=True)
class GridSettings:
    """How cells become drivable and how far points may snap."""

    occupied_threshold: int = 65  # cells at or above this occupancy (0..100) are obstacles
    unknown_is_free: bool = False
    robot_radius: float = 0.0  # meters: obstacles are inflated by this
    snap_tolerance: float = 0.5  # meters a point inside an obstacle may move to a free cell
    max_cells: int = MAX_MAP_CELLS  # larger maps are refused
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
        self.lattice_edges = (np.concatenate(tails), np.concatenate(heads),
                              np.concatenate(lengths))

    @cached_property
    def lattice(self) -> scipy.sparse.csr_matrix:
        """Return the lattice as an undirected graph: shape (L, L)."""
        tails, heads, lengths = self.lattice_edges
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
