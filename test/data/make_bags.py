"""
Write the rosbag2 (mcap) bags the node tests replay: ``python test/data/make_bags.py``.

Each ``build_*`` function returns the bag's messages with, per message, the
statuses the planner must answer it with (stage, a piece of the reason), so
the tests take their expectations from the same place as the bag.  Bags are
deterministic: running this again writes the same messages.

- ``replan``: 30 sites (latched), a depot, 8 robot poses each followed by an
  energy update (``budget_samples`` and ``remaining_energy`` in turn), a site
  update in between (planned at once).  Planner parameters: ``energy_per_meter: 2.0``.
- ``bad_input``: broken markers, NaN/inf/negative/empty energy, an
  unreachable goal, mixed frames, a frameless marker, too many sites (``max_sites: 25``), a site
  so far away that distances overflow.
- ``burst``: 10 sites and 1000 ``budget_samples`` at 1 kHz.
"""

from __future__ import annotations

from pathlib import Path
import shutil
import sys

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
import numpy as np
from std_msgs.msg import Float64, Float64MultiArray
from visualization_msgs.msg import Marker, MarkerArray

from nco2_ros.ros.tools.bags import BagMessage, write_bag
from nco2_ros.ros.qos import BUDGET_QOS, DEPOT_QOS, LATCHED, POSE_QOS

DATA = Path(__file__).resolve().parent
EPOCH = 1_700_000_000  # header stamps: seconds since the epoch at bag time 0
FRAME = 'map'

# Planner parameters each bag is meant for (the tests pass them as overrides).  The tests
# check plans against the configured cost model, so the node does not learn another.
PARAMETERS = {
    'replan': {'energy_per_meter': 2.0, 'arrival_radius': 1.0, 'p_f': 0.1,
               'learn_energy_model': False},
    'bad_input': {'max_sites': 25, 'arrival_radius': 1.0, 'p_f': 0.1,
                  'learn_energy_model': False},
    'burst': {'p_f': 0.1, 'learn_energy_model': False},
}


def stamp(t: float) -> Time:
    return Time(sec=EPOCH + int(t), nanosec=int(round((t % 1.0) * 1e9)))


def marker(key: tuple[str, int], x: float, y: float, text: str, t: float,
           frame: str = FRAME, action: int = Marker.ADD) -> Marker:
    item = Marker(ns=key[0], id=key[1], action=action, type=Marker.SPHERE, text=text)
    item.header.frame_id = frame
    item.header.stamp = stamp(t)
    item.pose.position.x, item.pose.position.y = float(x), float(y)
    item.pose.orientation.w = 1.0
    item.scale.x = item.scale.y = item.scale.z = 0.5
    item.color.g = item.color.a = 1.0
    return item


def pose(x: float, y: float, t: float, frame: str = FRAME) -> PoseStamped:
    item = PoseStamped()
    item.header.frame_id = frame
    item.header.stamp = stamp(t)
    item.pose.position.x, item.pose.position.y = float(x), float(y)
    item.pose.orientation.w = 1.0
    return item


class Bag:
    """Messages in time order, each with the statuses expected in answer."""

    def __init__(self) -> None:
        self.t = 0.0
        self.items: list[tuple[BagMessage, list[tuple[str, str]]]] = []

    def add(self, topic, message, qos, expect=(), dt=0.25) -> None:
        stamp_ns = EPOCH * 10**9 + int(round(self.t * 1e9))
        self.items.append((BagMessage(topic, stamp_ns, message, qos), list(expect)))
        self.t += dt

    def sites(self, markers, expect=()) -> None:
        self.add('/sample_sites', MarkerArray(markers=markers), LATCHED, expect)

    def robot(self, x, y, frame=FRAME) -> None:
        self.add('/robot_pose', pose(x, y, self.t, frame), POSE_QOS)

    def depot(self, x, y) -> None:
        self.add('/depot_pose', pose(x, y, self.t), DEPOT_QOS)

    def samples(self, values, expect=(('first', ''),), dt=0.25) -> None:
        self.add('/budget_samples', Float64MultiArray(data=[float(v) for v in values]),
                 BUDGET_QOS, expect, dt)

    def energy(self, value, expect=(('first', ''),)) -> None:
        self.add('/remaining_energy', Float64(data=float(value)), BUDGET_QOS, expect)

    @property
    def messages(self) -> list[BagMessage]:
        return [message for message, _ in self.items]


def field_sites(count: int, seed: int, spread: float = 20.0) -> list[tuple[float, float, str]]:
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-spread, spread, size=(count, 2)).round(2)
    rewards = rng.uniform(0.2, 2.0, size=count).round(2)
    return [(x, y, f'{r:.2f}') for (x, y), r in zip(xy, rewards)]


def build_replan() -> Bag:
    bag = Bag()
    sites = field_sites(30, seed=1)
    bag.sites([marker(('field', i), x, y, text, bag.t) for i, (x, y, text) in enumerate(sites)])
    bag.depot(0.0, 0.0)
    rng = np.random.default_rng(2)
    # The robot drives over sites 3, 11 and 20 (they become visited) and back.
    route = [(0.0, 0.0), (2.0, 1.0), sites[3][:2], (5.0, -3.0), sites[11][:2],
             sites[20][:2], (3.0, 2.0), (0.5, 0.5)]
    energy = 2.0 * 130.0  # energy_per_meter 2: about 130 m of travel
    previous = route[0]
    for k, here in enumerate(route):
        energy -= 2.0 * 1.1 * float(np.hypot(here[0] - previous[0], here[1] - previous[1]))
        previous = here
        bag.robot(*here)
        if k == 5:  # a changed site set is planned at once
            bag.sites([marker(('field', 7), *sites[7][:2], '', bag.t, action=Marker.DELETE),
                       marker(('field', 8), *sites[8][:2], '5.0', bag.t),
                       marker(('field', 30), -4.0, 6.0, '1.25', bag.t)],
                      expect=[('first', '')])
        if k % 2 == 0:
            bag.samples(rng.normal(energy, 0.03 * energy, size=16).round(3))
        else:
            bag.energy(round(energy, 3))
    return bag


def build_bad_input() -> Bag:
    bag = Bag()
    sites = field_sites(20, seed=3)
    markers = [marker(('field', i), x, y, text, bag.t) for i, (x, y, text) in enumerate(sites)]
    markers[4].text = 'abc'
    markers[5].text = ''
    markers[6].pose.position.x = float('nan')
    markers[7].header.frame_id = 'odom'
    bag.sites(markers, expect=[('input', 'default_reward used'), ('input', 'mixed frames'),
                               ('input', 'non-finite position')])
    bag.robot(0.0, 0.0)
    bag.samples([80.0, 82.0, 78.0], expect=[('first', 'default_reward used')])
    bag.samples([float('nan'), 80.0], expect=[('input', 'non-finite energy')])
    bag.samples([float('inf')], expect=[('input', 'non-finite energy')])
    bag.samples([-5.0, 80.0], expect=[('input', 'energy < 0')])
    bag.samples([], expect=[('input', 'no energy samples')])
    bag.energy(float('nan'), expect=[('input', 'non-finite energy')])
    bag.sites([], expect=[('input', 'no markers')])
    bag.robot(40.0, 0.0)
    bag.samples([5.0, 5.5], expect=[('failed', 'return to depot')])
    bag.energy(5.0, expect=[('failed', 'return to depot')])
    bag.robot(0.0, 0.0, frame='odom')
    bag.samples([80.0], expect=[('refused', 'mixed frames')])
    bag.robot(0.0, 0.0)
    extra = field_sites(10, seed=4)
    bag.sites([marker(('extra', i), x, y, text, bag.t) for i, (x, y, text) in enumerate(extra)],
              expect=[('refused', 'more than max_sites')])
    bag.samples([80.0], expect=[('refused', 'more than max_sites')])
    bag.sites([marker(('extra', i), x, y, '', bag.t, action=Marker.DELETE)
               for i, (x, y, _) in enumerate(extra)], expect=[('first', '')])
    bag.add('/depot_pose', pose(float('inf'), 0.0, bag.t), DEPOT_QOS,
            expect=[('input', 'depot_pose has a non-finite position')])
    frameless = marker(('field', 0), 1.0, 1.0, '1', bag.t, frame='')
    bag.sites([frameless], expect=[('input', 'empty header.frame_id')])
    # Finite, but its distances overflow to inf.
    bag.sites([marker(('far', 0), 1e308, 0.0, '1', bag.t)],
              expect=[('refused', 'no valid problem')])
    bag.samples([80.0], expect=[('refused', 'no valid problem')])
    bag.sites([marker(('far', 0), 0.0, 0.0, '', bag.t, action=Marker.DELETE)],
              expect=[('first', '')])
    bag.samples([60.0, 61.0], expect=[('first', '')])
    return bag


def build_burst() -> Bag:
    bag = Bag()
    sites = field_sites(10, seed=5)
    bag.sites([marker(('field', i), x, y, text, bag.t) for i, (x, y, text) in enumerate(sites)])
    bag.robot(0.0, 0.0)
    for k in range(1000):
        # Coalesced: no fixed answer per message; the last budget is unique.
        bag.samples([70.0 + 0.01 * k, 71.0 + 0.01 * k], expect=(), dt=0.001)
    return bag


BUILDERS = {'replan': build_replan, 'bad_input': build_bad_input, 'burst': build_burst}


def main(target: Path = DATA) -> None:
    for name, build in BUILDERS.items():
        path = target / name
        if path.exists():
            shutil.rmtree(path)
        write_bag(path, build().messages)
        size = sum(f.stat().st_size for f in path.iterdir())
        print(f'{path}: {len(build().messages)} messages, {size} bytes')


if __name__ == '__main__':
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else DATA)
