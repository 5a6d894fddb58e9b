"""
Occupancy maps as ``nav_msgs/OccupancyGrid`` holds them, read and written as map_server files.

Cell conventions are those of ``nav_msgs/OccupancyGrid``: ``occupancy[row, col]``
with row 0 at the origin (y up), values -1 (unknown) or 0..100 (occupancy in
percent); map files follow map_server's YAML + PGM format (trinary mode).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
import hashlib
import math
from pathlib import Path

import numpy as np
from PIL import Image
import yaml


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
