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

import math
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


def write_mission_bag(path: Path = HERE / 'mission_bag', sites: int = 8, rate: float = 1.3,
                      capacity: float = 500.0, seed: int = 0) -> Path:
    """Write the bag of a robot spending ``rate`` Wh/m on straight legs between sites."""
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import BatteryState
    from visualization_msgs.msg import Marker, MarkerArray

    from nco2_ros.ros.qos import BATTERY_QOS, POSE_QOS, SITES_QOS
    from nco2_ros.ros.tools.bags import BagMessage, write_bag

    rng = np.random.default_rng(seed)
    points = rng.uniform(0.0, 25.0, (sites, 2))
    markers = []
    for i, (x, y) in enumerate(points):
        marker = Marker(ns='site', id=i, text='1')
        marker.header.frame_id = 'map'
        marker.pose.position.x, marker.pose.position.y = float(x), float(y)
        markers.append(marker)
    messages = [BagMessage('/sample_sites', 1, MarkerArray(markers=markers), SITES_QOS)]
    here, energy, stamp = np.zeros(2), 0.8 * capacity, 2
    for target in [*points, np.zeros(2)]:
        length = float(np.linalg.norm(target - here))
        cost = rate * length * (0.5 + 0.5 * rng.exponential())  # one draw per leg
        steps = max(1, math.ceil(length / 0.5))
        for step in range(1, steps + 1):
            energy -= cost / steps
            pose = PoseStamped()
            pose.header.frame_id = 'map'
            pose.pose.position.x, pose.pose.position.y = map(
                float, here + (target - here) * step / steps)
            reading = BatteryState(present=True, charge=math.nan, voltage=math.nan,
                                   percentage=round(energy / capacity, 3))
            messages += [BagMessage('/robot_pose', stamp, pose, POSE_QOS),
                         BagMessage('/battery_status', stamp + 1, reading, BATTERY_QOS)]
            stamp += 2
        here = target
    shutil.rmtree(path, ignore_errors=True)
    return write_bag(path, messages)


if __name__ == '__main__':
    write_map_example()
    write_mission_bag()
