"""Polylines of routes: simplified, densified and measured."""

import math

import numpy as np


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
