"""The SOPCC instance of points on a map, with the points the map moved or left out."""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from nco2_ros.core.problem import Problem
from nco2_ros.maps.geodesics import Geodesics, geodesics
from nco2_ros.maps.grid import DrivableGrid
from nco2_ros.maps.occupancy import MapError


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
