"""
TSPLIB instances as SOPCC problems.

Coordinates are kept as floats and edge lengths are continuous (no TSPLIB
rounding), as in the paper: Euclidean for ``EUC_2D`` and ``CEIL_2D``, the
pseudo-Euclidean ``sqrt((dx^2 + dy^2) / 10)`` for ``ATT``, and the TSPLIB
great-circle distance in km for ``GEO``; ``EXPLICIT`` graphs (a road network's
distance matrix) give their ``EDGE_WEIGHT_SECTION`` in one of the formats of
``EXPLICIT_FORMATS``.  Optimal tours are measured with the TSPLIB integer rules,
the convention that defines the paper's budgets; ``distances(integer=True)``
measures every edge so (the convention of OPLib's cost limits).
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from pathlib import Path

import numpy as np

from nco2_ros.core.costs import CostModel
from nco2_ros.core.problem import euclidean_distances, Problem

SUPPORTED_EDGE_WEIGHT_TYPES = ('EUC_2D', 'CEIL_2D', 'ATT', 'GEO', 'EXPLICIT')
# EDGE_WEIGHT_FORMATs of EXPLICIT graphs; a *_COL format of a symmetric matrix lists the
# same numbers as the *_ROW format of the other triangle.
EXPLICIT_FORMATS = ('FULL_MATRIX', 'UPPER_ROW', 'LOWER_ROW', 'UPPER_DIAG_ROW', 'LOWER_DIAG_ROW',
                    'UPPER_COL', 'LOWER_COL', 'UPPER_DIAG_COL', 'LOWER_DIAG_COL')
_SAME_AS_ROW = {'UPPER_COL': 'LOWER_ROW', 'LOWER_COL': 'UPPER_ROW',
                'UPPER_DIAG_COL': 'LOWER_DIAG_ROW', 'LOWER_DIAG_COL': 'UPPER_DIAG_ROW'}
_EARTH_RADIUS_KM = 6378.388


@dataclass(frozen=True)
class TsplibInstance:
    """
    A TSPLIB graph: vertex coordinates or an explicit matrix, and how edges are measured.

    ``coordinates`` are the ``NODE_COORD_SECTION`` (with ``EXPLICIT`` weights: the
    ``DISPLAY_DATA_SECTION``, only drawn, or None); ``weights`` the ``EXPLICIT``
    matrix ``[N, N]`` (its diagonal 0), None for the other edge weight types.
    """

    name: str
    edge_weight_type: str
    coordinates: np.ndarray | None  # shape: (N, 2)
    weights: np.ndarray | None = None  # shape: (N, N), EXPLICIT only

    @property
    def num_vertices(self) -> int:
        return (self.weights if self.weights is not None else self.coordinates).shape[0]

    def distances(self, integer: bool = False) -> np.ndarray:
        """
        Edge lengths ``[N, N]``: continuous, or TSPLIB's integer distances with ``integer``.

        TSPLIB rounds ``EUC_2D`` to the nearest integer (``nint``), ``CEIL_2D`` up,
        ``ATT`` up unless nint is exact and ``GEO`` down after adding 1 (self-edges
        0); ``EXPLICIT`` weights are the file's numbers either way.
        """
        if self.weights is not None:
            return self.weights
        if self.edge_weight_type in ('EUC_2D', 'CEIL_2D'):
            exact = euclidean_distances(self.coordinates)
        elif self.edge_weight_type == 'ATT':
            exact = euclidean_distances(self.coordinates) / math.sqrt(10.0)
        else:
            exact = _geo_distances(self.coordinates)
        if not integer:
            return exact
        rounded = tsplib_rounded(exact, self.edge_weight_type)
        np.fill_diagonal(rounded, 0.0)
        return rounded

    def tour_length(self, tour: list[int]) -> int:
        """Measure a closed tour with the TSPLIB integer distance of the edge weight type."""
        nodes = np.asarray(tour + tour[:1])
        if self.weights is not None:
            return int(self.weights[nodes[:-1], nodes[1:]].sum())
        exact = self.distances()[nodes[:-1], nodes[1:]]
        return int(tsplib_rounded(exact, self.edge_weight_type).sum())

    def to_problem(
        self,
        rewards: np.ndarray,
        budget: float | np.ndarray,
        p_f: float,
        start: int = 0,
        goal: int | None = None,
        cost_model: CostModel | None = None,
        integer: bool = False,
    ) -> Problem:
        """
        Make an SOPCC problem on this graph; the goal defaults to the last vertex.

        ``integer`` measures edges with TSPLIB's integer distances.  An ``EXPLICIT``
        graph's problem has no coordinates: its display data need not match its
        distances, and the nearest-neighbour search trusts a problem's coordinates.
        """
        n = self.num_vertices
        kwargs = {} if cost_model is None else {'cost_model': cost_model}
        return Problem(
            distances=self.distances(integer=integer),
            rewards=rewards,
            start=start,
            goal=n - 1 if goal is None else goal,
            budget=budget,
            p_f=p_f,
            coordinates=self.coordinates if self.weights is None else None,
            name=self.name,
            **kwargs,
        )


def tsplib_rounded(exact: np.ndarray, edge_weight_type: str) -> np.ndarray:
    """Round continuous lengths as TSPLIB does for ``edge_weight_type`` (floats of integers)."""
    if edge_weight_type == 'EUC_2D':
        return np.floor(exact + 0.5)
    if edge_weight_type == 'CEIL_2D':
        return np.ceil(exact)
    if edge_weight_type == 'ATT':
        rounded = np.floor(exact + 0.5)
        return np.where(rounded < exact, rounded + 1.0, rounded)
    if edge_weight_type == 'GEO':
        return np.floor(exact + 1.0)
    return np.asarray(exact, dtype=np.float64)  # EXPLICIT: the file's numbers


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


@dataclass(frozen=True)
class TsplibFile:
    """A TSPLIB-style file as read: its ``KEY : value`` lines and its sections' numbers."""

    path: Path
    header: dict[str, str]  # keys upper-case
    sections: dict[str, list[list[float]]]  # 'NODE_COORD_SECTION': one list per line

    def numbers(self, section: str) -> np.ndarray:
        """Return every number of ``section`` in order (empty when the file has none)."""
        return np.array([v for row in self.sections.get(section, []) for v in row],
                        dtype=np.float64)


def read_sections(path: str | Path) -> TsplibFile:
    """
    Read a TSPLIB-style file (``.tsp``, OPLib's ``.oplib``): header lines and sections.

    A section is a line ``NAME_SECTION`` followed by lines of numbers, up to the
    next keyword line or ``EOF``; header lines are ``KEY : value``.
    """
    path = Path(path)
    header: dict[str, str] = {}
    sections: dict[str, list[list[float]]] = {}
    rows: list[list[float]] | None = None
    for line_number, line in enumerate(path.read_text().splitlines(), start=1):
        text = line.strip()
        if not text:
            continue
        if text == 'EOF':
            break
        if text[0].isalpha():
            key, sep, value = text.partition(':')
            key = key.strip().upper()
            if key.endswith('_SECTION') and not value.strip():
                rows = sections.setdefault(key, [])
                continue
            if not sep:
                raise ValueError(f'{path}: cannot parse header line {text!r}')
            header[key] = value.strip()
            rows = None
            continue
        if rows is None:
            raise ValueError(f'{path}: line {line_number}: numbers outside a section: {text!r}')
        try:
            rows.append([float(field) for field in text.split()])
        except ValueError:
            raise ValueError(f'{path}: line {line_number}: cannot parse {text!r}') from None
    return TsplibFile(path, header, sections)


def read_tsplib(path: str | Path) -> TsplibInstance:
    """Parse a TSPLIB ``.tsp`` file: ``NODE_COORD_SECTION`` or ``EXPLICIT`` edge weights."""
    return tsplib_instance(read_sections(path))


def tsplib_instance(tsplib_file: TsplibFile) -> TsplibInstance:
    """Return the graph of a file read by :func:`read_sections` (checked)."""
    path, header = tsplib_file.path, tsplib_file.header
    edge_weight_type = header.get('EDGE_WEIGHT_TYPE', '')
    explicit = edge_weight_type == 'EXPLICIT'
    if edge_weight_type not in SUPPORTED_EDGE_WEIGHT_TYPES or (
            explicit and 'EDGE_WEIGHT_SECTION' not in tsplib_file.sections):
        raise ValueError(
            f'{path}: EDGE_WEIGHT_TYPE {edge_weight_type or "(missing)"} is not supported'
            + (' without an EDGE_WEIGHT_SECTION' if explicit else '')
            + f'; supported: {", ".join(SUPPORTED_EDGE_WEIGHT_TYPES)}'
        )
    coordinates = _section_coordinates(
        tsplib_file, 'DISPLAY_DATA_SECTION' if explicit else 'NODE_COORD_SECTION')
    if explicit:
        if 'DIMENSION' not in header:
            raise ValueError(f'{path}: EXPLICIT edge weights need a DIMENSION')
        weights = explicit_matrix(tsplib_file.numbers('EDGE_WEIGHT_SECTION'),
                                  _dimension(header, path),
                                  header.get('EDGE_WEIGHT_FORMAT', ''), path)
        if coordinates is not None and len(coordinates) != weights.shape[0]:
            coordinates = None  # display data of other nodes: nothing to draw with
        return TsplibInstance(header.get('NAME', path.stem), edge_weight_type, coordinates,
                              weights)
    if coordinates is None:
        raise ValueError(f'{path}: no NODE_COORD_SECTION')
    dimension = _dimension(header, path, len(coordinates))
    if dimension != len(coordinates):
        raise ValueError(f'{path}: DIMENSION is {dimension} but {len(coordinates)} nodes listed')
    return TsplibInstance(
        name=header.get('NAME', path.stem),
        edge_weight_type=edge_weight_type,
        coordinates=coordinates,
    )


def explicit_matrix(values: np.ndarray, n: int, edge_weight_format: str,
                    path: str | Path = 'EDGE_WEIGHT_SECTION') -> np.ndarray:
    """
    Return the ``[n, n]`` matrix of an ``EDGE_WEIGHT_SECTION``'s numbers in its format.

    Triangular formats are mirrored (symmetric); a ``FULL_MATRIX`` is kept as it
    is, asymmetric or not.  The diagonal is set to 0 (some files put a large number
    there: a self-edge is never travelled).  Weights must be finite and >= 0.
    """
    fmt = _SAME_AS_ROW.get(edge_weight_format, edge_weight_format)
    if fmt not in EXPLICIT_FORMATS:
        raise ValueError(f'{path}: EDGE_WEIGHT_FORMAT {edge_weight_format or "(missing)"} is '
                         f'not supported; supported: {", ".join(EXPLICIT_FORMATS)}')
    if fmt == 'FULL_MATRIX':
        expected = n * n
    else:
        rows, cols = {'UPPER_ROW': np.triu_indices(n, 1), 'LOWER_ROW': np.tril_indices(n, -1),
                      'UPPER_DIAG_ROW': np.triu_indices(n), 'LOWER_DIAG_ROW': np.tril_indices(n)
                      }[fmt]
        expected = rows.size
    if values.size != expected:
        raise ValueError(f'{path}: EDGE_WEIGHT_SECTION ({edge_weight_format}, DIMENSION {n}) '
                         f'needs {expected} numbers, found {values.size}')
    if not (np.all(np.isfinite(values)) and np.all(values >= 0.0)):
        raise ValueError(f'{path}: edge weights must be finite and >= 0')
    if fmt == 'FULL_MATRIX':
        matrix = values.reshape(n, n).copy()
    else:
        matrix = np.zeros((n, n))
        matrix[rows, cols] = values
        matrix[cols, rows] = values
    np.fill_diagonal(matrix, 0.0)
    return matrix


def _dimension(header: dict[str, str], path: Path, default: int | None = None) -> int:
    text = header.get('DIMENSION')
    if text is None:
        return default
    try:
        dimension = int(text)
    except ValueError:
        raise ValueError(f'{path}: DIMENSION must be an integer, got {text!r}') from None
    if dimension < 1:
        raise ValueError(f'{path}: DIMENSION must be >= 1, got {dimension}')
    return dimension


def _section_coordinates(tsplib_file: TsplibFile, section: str) -> np.ndarray | None:
    """Return the ``index x y`` rows of ``section`` as coordinates (None: no such section)."""
    rows = tsplib_file.sections.get(section)
    if not rows:
        return None
    for row in rows:
        if len(row) < 3:
            text = ' '.join(f'{v:g}' for v in row)
            raise ValueError(f'{tsplib_file.path}: cannot parse node line {text!r}')
    return np.array([row[1:3] for row in rows], dtype=np.float64)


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
