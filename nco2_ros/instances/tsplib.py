"""
TSPLIB instances as SOPCC problems.

Coordinates are kept as floats and edge lengths are continuous (no TSPLIB
rounding), as in the paper: Euclidean for ``EUC_2D`` and ``CEIL_2D``, the
pseudo-Euclidean ``sqrt((dx^2 + dy^2) / 10)`` for ``ATT``, and the TSPLIB
great-circle distance in km for ``GEO``.  Optimal tours are measured with the
TSPLIB integer rules, the convention that defines the paper's budgets.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from pathlib import Path

import numpy as np

from nco2_ros.core.costs import CostModel
from nco2_ros.core.problem import euclidean_distances, Problem

SUPPORTED_EDGE_WEIGHT_TYPES = ('EUC_2D', 'CEIL_2D', 'ATT', 'GEO')
_EARTH_RADIUS_KM = 6378.388


@dataclass(frozen=True)
class TsplibInstance:
    """Vertex coordinates of a TSPLIB file and how its edges are measured."""

    name: str
    edge_weight_type: str
    coordinates: np.ndarray  # shape: (N, 2)

    @property
    def num_vertices(self) -> int:
        return self.coordinates.shape[0]

    def distances(self) -> np.ndarray:
        """Continuous edge lengths ``[N, N]``."""
        if self.edge_weight_type in ('EUC_2D', 'CEIL_2D'):
            return euclidean_distances(self.coordinates)
        if self.edge_weight_type == 'ATT':
            return euclidean_distances(self.coordinates) / math.sqrt(10.0)
        return _geo_distances(self.coordinates)

    def tour_length(self, tour: list[int]) -> int:
        """Measure a closed tour with the TSPLIB integer distance of the edge weight type."""
        nodes = np.asarray(tour + tour[:1])
        exact = self.distances()[nodes[:-1], nodes[1:]]
        if self.edge_weight_type == 'EUC_2D':
            return int(np.floor(exact + 0.5).sum())
        if self.edge_weight_type == 'CEIL_2D':
            return int(np.ceil(exact).sum())
        if self.edge_weight_type == 'ATT':
            rounded = np.floor(exact + 0.5)
            return int(np.where(rounded < exact, rounded + 1, rounded).sum())
        return int(np.floor(exact + 1.0).sum())

    def to_problem(
        self,
        rewards: np.ndarray,
        budget: float | np.ndarray,
        p_f: float,
        start: int = 0,
        goal: int | None = None,
        cost_model: CostModel | None = None,
    ) -> Problem:
        """Make an SOPCC problem on this graph; the goal defaults to the last vertex."""
        n = self.num_vertices
        kwargs = {} if cost_model is None else {'cost_model': cost_model}
        return Problem(
            distances=self.distances(),
            rewards=rewards,
            start=start,
            goal=n - 1 if goal is None else goal,
            budget=budget,
            p_f=p_f,
            coordinates=self.coordinates,
            name=self.name,
            **kwargs,
        )


def benchmark_rewards(num_vertices: int, seed: int) -> np.ndarray:
    """Draw rewards on TSPLIB graphs by convention: U[0, 1) from ``default_rng(seed)``."""
    return np.random.default_rng(seed).random(num_vertices)


def number_lines(path: str | Path, what: str = 'numbers') -> list[tuple[int, list[float]]]:
    """
    Return the numbers of a text file, line by line: ``(line number, numbers)`` per line.

    Numbers are whitespace separated; ``#`` starts a comment; lines without a number
    are skipped.  Anything else is a ValueError naming the file, the line and the text.
    """
    rows = []
    with open(path) as handle:
        for line_number, line in enumerate(handle, start=1):
            fields = line.partition('#')[0].split()
            if not fields:
                continue
            try:
                rows.append((line_number, [float(field) for field in fields]))
            except ValueError:
                bad = next(f for f in fields if not _is_number(f))
                raise ValueError(f'{path}: line {line_number}: {bad!r} is not a number '
                                 f'({what})') from None
    return rows


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def read_rewards(path: str | Path, num_vertices: int) -> np.ndarray:
    """Rewards from a text file, one number per vertex (whitespace or newline separated)."""
    rows = number_lines(path, 'rewards must be numbers')
    values = [value for _, numbers in rows for value in numbers]
    if len(values) != num_vertices:
        widths = {len(numbers) for _, numbers in rows}
        found = f'{len(rows)} line{"s" * (len(rows) != 1)}'
        if widths - {1}:
            found += (f' of {widths.pop()} numbers' if len(widths) == 1
                      else f' of {len(values)} numbers in all')
        raise ValueError(f'{path}: expected {num_vertices} rewards, one per line; found {found}')
    for line_number, numbers in rows:
        for value in numbers:
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f'{path}: line {line_number}: a reward must be finite and '
                                 f'>= 0, got {value:g}')
    rewards = np.array(values, dtype=np.float64)
    check_reward_sum(path, rewards)
    return rewards


def check_reward_sum(path: str | Path, rewards: np.ndarray) -> None:
    """Raise ValueError when finite ``rewards`` (of the file ``path``) have no finite sum."""
    with np.errstate(over='ignore'):
        total = float(np.sum(rewards))
    if not math.isfinite(total):
        raise ValueError(f'{path}: the rewards\' sum overflows (the largest is '
                         f'{float(np.max(rewards)):g}): scale them down')


def read_tsplib(path: str | Path) -> TsplibInstance:
    """Parse a TSPLIB ``.tsp`` file with ``NODE_COORD_SECTION``."""
    path = Path(path)
    header: dict[str, str] = {}
    coordinates: list[tuple[float, float]] = []
    lines = path.read_text().splitlines()
    line_iter = iter(lines)
    for line in line_iter:
        text = line.strip()
        if not text:
            continue
        if text.startswith('NODE_COORD_SECTION'):
            coordinates = _read_coordinates(path, line_iter)
            break
        if text == 'EOF':
            break
        key, sep, value = text.partition(':')
        if not sep:
            raise ValueError(f'{path}: cannot parse header line {text!r}')
        header[key.strip().upper()] = value.strip()
    edge_weight_type = header.get('EDGE_WEIGHT_TYPE', '')
    if edge_weight_type not in SUPPORTED_EDGE_WEIGHT_TYPES:
        raise ValueError(
            f'{path}: EDGE_WEIGHT_TYPE {edge_weight_type or "(missing)"} is not supported; '
            f'supported: {", ".join(SUPPORTED_EDGE_WEIGHT_TYPES)}'
        )
    if not coordinates:
        raise ValueError(f'{path}: no NODE_COORD_SECTION')
    dimension = int(header.get('DIMENSION', len(coordinates)))
    if dimension != len(coordinates):
        raise ValueError(f'{path}: DIMENSION is {dimension} but {len(coordinates)} nodes listed')
    return TsplibInstance(
        name=header.get('NAME', path.stem),
        edge_weight_type=edge_weight_type,
        coordinates=np.asarray(coordinates, dtype=np.float64),
    )


def read_tour(path: str | Path) -> list[int]:
    """Parse a TSPLIB ``.tour`` file into 0-based vertex indices."""
    path = Path(path)
    tour: list[int] = []
    in_section = False
    for line in path.read_text().splitlines():
        text = line.strip()
        if text.startswith('TOUR_SECTION'):
            in_section = True
            continue
        if not in_section or not text:
            continue
        for token in text.split():
            if token in ('-1', 'EOF'):
                return tour
            tour.append(int(token) - 1)
    if not tour:
        raise ValueError(f'{path}: no TOUR_SECTION')
    return tour


def _read_coordinates(path: Path, line_iter) -> list[tuple[float, float]]:
    coordinates = []
    for line in line_iter:
        text = line.strip()
        if not text:
            continue
        if text == 'EOF' or text[0].isalpha():
            break
        fields = text.split()
        if len(fields) < 3:
            raise ValueError(f'{path}: cannot parse node line {text!r}')
        coordinates.append((float(fields[1]), float(fields[2])))
    return coordinates


def _geo_distances(coordinates: np.ndarray) -> np.ndarray:
    # TSPLIB's GEO: DDD.MM degrees-and-minutes, then its own spherical formula.
    degrees = np.trunc(coordinates)
    radians = np.pi * (degrees + 5.0 * (coordinates - degrees) / 3.0) / 180.0
    latitude, longitude = radians[:, 0], radians[:, 1]
    q1 = np.cos(longitude[:, None] - longitude[None, :])
    q2 = np.cos(latitude[:, None] - latitude[None, :])
    q3 = np.cos(latitude[:, None] + latitude[None, :])
    inner = np.clip(0.5 * ((1.0 + q1) * q2 - (1.0 - q1) * q3), -1.0, 1.0)
    distances = _EARTH_RADIUS_KM * np.arccos(inner)
    np.fill_diagonal(distances, 0.0)
    return distances
