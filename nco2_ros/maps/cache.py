"""
The geodesics of the latest map, kept between plans: the distance field of every point seen.

Up to ``DENSE_FIELDS`` sites every field covers the whole lattice; beyond, the
goal and ``HUBS`` sites spread over the map get such fields, and every other
site a field bounded to reach about its ``FIELD_NEIGHBOURS`` nearest.
"""

from __future__ import annotations

import numpy as np
import scipy.spatial

from nco2_ros.core.problem import euclidean_distances, with_first_moved, with_first_row
from nco2_ros.maps.geodesics import Geodesics, geodesics, joined_row, source_fields, SourceField
from nco2_ros.maps.grid import DrivableGrid, GridSettings, Joint
from nco2_ros.maps.occupancy import OccupancyMap

DENSE_FIELDS = 200  # up to this many sites, every site's field covers the whole lattice
FIELD_NEIGHBOURS = 16  # beyond, each site's field reaches at least this many others (if it can)
HUBS = 8  # sites spread over the map that get whole fields too, with the goal
_DETOUR = 2.0  # a field first searches this many times the crow's way to its FIELD_NEIGHBOURS-th
_FURTHER = 3.0  # and this much further when that reached fewer
_MAX_BOUNDED = 20_000  # bounded fields cached (~50 kB each on a 100 x 100 m map)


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
        that reaches about its ``FIELD_NEIGHBOURS`` nearest (:class:`Geodesics`).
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
        reach = _reach(points[1:], FIELD_NEIGHBOURS) + grid.straight_reach
        for attempt in range(2):
            full = dict(zip(sorted(hubs), self._full(grid, [keys[h] for h in sorted(hubs)])))
            bounded = self._within(grid, keys, reach, hubs)
            cached = [full[i] if i in hubs else bounded[i] for i in range(len(keys))]
            found = geodesics(grid, points, [None] + [field for _, field in cached],
                              [grid.join(points[0])] + [joint for joint, _ in cached])
            # Sites that reached fewer than FIELD_NEIGHBOURS others search again, further.
            joined = found.via if found.via is not None else np.full(found.distances.shape, -1)
            reached = (np.isfinite(found.distances) & (joined < 0)).sum(1)[1:] - 1
            short = [i for i in range(len(keys)) if i not in hubs and reached[i] < FIELD_NEIGHBOURS
                     and cached[i][1] is not None]
            if attempt or not short:
                self._last = (grid, keys, found)
                self._without_start = frozenset(pair for pair in found.direct if 0 not in pair)
                return found
            reach[short] *= _FURTHER

    def _robot_moved(self, grid: DrivableGrid, found: Geodesics, start) -> Geodesics:
        """Return ``found`` with the robot at ``start``: its row is all that changes."""
        joint = grid.join(start)
        row, via_row, straight = joined_row(grid, joint, found)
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
        for key, joint, field in zip(missing, joints, source_fields(grid, joints)):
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
        for i, joint, field in zip(missing, joints, source_fields(grid, joints, reach[missing])):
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
