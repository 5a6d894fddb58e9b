"""Orchard maps for tests and demos: tree rows as obstacles and sample sites in the alleys."""

from __future__ import annotations

import numpy as np

from nco2_ros.maps.occupancy import OccupancyMap


def orchard_map(width: float = 60.0, height: float = 50.0, resolution: float = 0.1,
                row_spacing: float = 4.0, row_width: float = 0.6, headland: float = 5.0,
                frame_id: str = 'map', origin: tuple[float, float] = (0.0, 0.0)):
    """
    Return an orchard map and the x of its alley centres (world coordinates).

    Tree rows (occupied strips ``row_width`` wide, every ``row_spacing`` m from the
    map's west edge at ``origin``) run along y between headlands of ``headland`` m
    at the bottom and top, where the robot can change alleys.
    """
    columns, rows = round(width / resolution), round(height / resolution)
    occupancy = np.zeros((rows, columns), dtype=np.int8)
    low, high = round(headland / resolution), rows - round(headland / resolution)
    tree_x = np.arange(row_spacing, width - row_spacing / 2, row_spacing)  # from the west edge
    for x in tree_x:
        first = round((x - row_width / 2) / resolution)
        occupancy[low:high, first:first + max(1, round(row_width / resolution))] = 100
    alleys = np.concatenate([[tree_x[0] / 2], (tree_x[:-1] + tree_x[1:]) / 2,
                             [(tree_x[-1] + width) / 2]])
    return OccupancyMap(occupancy, resolution, origin, frame_id), alleys + origin[0]


def orchard_sites(alleys: np.ndarray, count: int, height: float, headland: float,
                  seed: int | np.random.Generator) -> np.ndarray:
    """Sample sites in the alleys, between the headlands: shape (count, 2)."""
    rng = np.random.default_rng(seed)  # a generator given is used as it is
    x = rng.choice(alleys, size=count)
    y = rng.uniform(headland + 1.0, height - headland - 1.0, size=count)
    return np.stack([x, y], 1)
