"""
Write the README's example inputs into this folder (run from the repository root).

- ``orchard.yaml`` + ``orchard.pgm``: a 30 m x 24 m orchard at 0.1 m (map_server's
  YAML + PGM, trinary): tree rows every 4 m as obstacles, 5 m headlands;
- ``sites.txt``: ``x y reward`` per line for ``nco2-solve --map``: row 0 is the robot
  on the south headland, then 12 sample sites in the alleys, then the depot (the last
  row, the default goal) beside the robot;
- ``mission_bag/``: a rosbag2 (mcap) of a robot visiting 8 sites while its battery gauge
  (a percentage of 500 Wh, quantized to 0.1 %) is read every 0.5 m; it spends 1.3 Wh/m
  (kappa 0.5), for ``nco2-calibrate``.

    .venv/bin/python examples/make_examples.py
"""

from __future__ import annotations

from pathlib import Path
import shutil

import numpy as np

from nco2_ros.maps.orchard import orchard_map, orchard_sites

HERE = Path(__file__).resolve().parent
WIDTH, HEIGHT, HEADLAND = 30.0, 24.0, 5.0
ROBOT, DEPOT = (2.5, 2.5), (3.5, 2.5)


def write_map_example(folder: Path = HERE) -> None:
    """Write ``orchard.yaml``, ``orchard.pgm`` and ``sites.txt``."""
    field, alleys = orchard_map(WIDTH, HEIGHT, 0.1, headland=HEADLAND)
    field.save(folder / 'orchard.yaml')
    sites = orchard_sites(alleys, 12, HEIGHT, HEADLAND, seed=0)
    rewards = np.random.default_rng(1).integers(1, 4, len(sites))
    lines = [f'{ROBOT[0]:.1f} {ROBOT[1]:.1f} 0']
    lines += [f'{x:.2f} {y:.2f} {r}' for (x, y), r in zip(sites, rewards)]
    lines += [f'{DEPOT[0]:.1f} {DEPOT[1]:.1f} 0']
    (folder / 'sites.txt').write_text('\n'.join(lines) + '\n')


def write_mission_bag(path: Path = HERE / 'mission_bag') -> Path:
    """Write the calibration bag: 8 sites in 25 m, 1.3 Wh/m from a 500 Wh battery."""
    from nco2_ros.ros.tools.bags import write_gauge_bag

    shutil.rmtree(path, ignore_errors=True)
    return write_gauge_bag(path, sites=8, rate=1.3, capacity=500.0, seed=0, area=25.0,
                           namespace='')


if __name__ == '__main__':
    write_map_example()
    write_mission_bag()
