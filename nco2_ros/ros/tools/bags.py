"""
rosbag2 (mcap) bags as rclpy messages, and their replay into and recording from a ROS graph.

``rosbags`` reads and writes the files (no rosbag2 installation needed);
rclpy's serialization converts between CDR bytes and the generated message
classes, so the objects a bag yields go straight to publishers.  Bag topics
are absolute (``/sample_sites``); replay and recording put them under a
namespace.
"""

from __future__ import annotations

from dataclasses import dataclass
import importlib
import math
from pathlib import Path
import threading
import time
from typing import Callable, Iterable

import numpy as np
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores

_DURABILITY = {DurabilityPolicy.TRANSIENT_LOCAL: QosDurability.TRANSIENT_LOCAL,
               DurabilityPolicy.VOLATILE: QosDurability.VOLATILE}
_RELIABILITY = {ReliabilityPolicy.RELIABLE: QosReliability.RELIABLE,
                ReliabilityPolicy.BEST_EFFORT: QosReliability.BEST_EFFORT}


def type_name(message: object) -> str:
    """Return the ROS type name of a message object, e.g. ``nav_msgs/msg/Path``."""
    kind = type(message)
    return f'{kind.__module__.split(".")[0]}/msg/{kind.__name__}'


def message_class(name: str) -> type:
    package, _, kind = name.split('/')
    return getattr(importlib.import_module(f'{package}.msg'), kind)


def to_bag_qos(profile: QoSProfile) -> Qos:
    """Convert a profile to the ``offered_qos_profiles`` entry rosbag2 stores."""
    zero = QosTime(sec=0, nsec=0)
    return Qos(history=QosHistory.KEEP_LAST, depth=profile.depth,
               reliability=_RELIABILITY[profile.reliability],
               durability=_DURABILITY[profile.durability], deadline=zero, lifespan=zero,
               liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=zero,
               avoid_ros_namespace_conventions=False)


def from_bag_qos(qos: Qos) -> QoSProfile:
    reliability = {v: k for k, v in _RELIABILITY.items()}.get(
        qos.reliability, ReliabilityPolicy.RELIABLE)
    durability = {v: k for k, v in _DURABILITY.items()}.get(
        qos.durability, DurabilityPolicy.VOLATILE)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(qos.depth, 1),
                      reliability=reliability, durability=durability)


@dataclass(frozen=True)
class BagMessage:
    """One message of a bag: topic, time stamp (ns), the rclpy message, its offered QoS."""

    topic: str
    stamp_ns: int
    message: object
    qos: QoSProfile


class BagWriter:
    """Write rclpy messages to a new rosbag2 directory with mcap storage (a context manager)."""

    def __init__(self, path: str | Path) -> None:
        self._writer = Writer(Path(path), version=Writer.VERSION_LATEST,
                              storage_plugin=StoragePlugin.MCAP)
        self._typestore = get_typestore(Stores.ROS2_JAZZY)
        self._connections: dict[str, object] = {}

    def __enter__(self) -> BagWriter:
        self._writer.open()
        return self

    def __exit__(self, *exc_info) -> None:
        self._writer.close()

    def write(self, topic: str, message: object, stamp_ns: int, qos: QoSProfile) -> None:
        if topic not in self._connections:
            self._connections[topic] = self._writer.add_connection(
                topic, type_name(message), typestore=self._typestore,
                offered_qos_profiles=[to_bag_qos(qos)])
        self._writer.write(self._connections[topic], stamp_ns, serialize_message(message))


def write_bag(path: str | Path, messages: Iterable[BagMessage]) -> Path:
    with BagWriter(path) as writer:
        for item in messages:
            writer.write(item.topic, item.message, item.stamp_ns, item.qos)
    return Path(path)


def read_bag(path: str | Path) -> list[BagMessage]:
    """Return every message of a rosbag2 bag, in time order."""
    messages = []
    with Reader(Path(path)) as reader:
        classes = {c.id: message_class(c.msgtype) for c in reader.connections}
        for connection, stamp, data in reader.messages():
            profiles = connection.ext.offered_qos_profiles
            qos = from_bag_qos(profiles[0]) if profiles else QoSProfile(depth=10)
            messages.append(BagMessage(connection.topic, stamp,
                                       deserialize_message(data, classes[connection.id]), qos))
    return sorted(messages, key=lambda item: item.stamp_ns)


def qualified(namespace: str, topic: str) -> str:
    """Put an absolute bag topic under ``namespace`` (``'/robot1'`` or ``''``)."""
    return namespace.rstrip('/') + '/' + topic.lstrip('/')


class Replayer:
    """Publish bag messages on their topics (under a namespace) with the QoS they were offered."""

    def __init__(self, node: Node, messages: Iterable[BagMessage], namespace: str = '') -> None:
        self._publishers = {}
        for item in messages:
            if item.topic not in self._publishers:
                self._publishers[item.topic] = node.create_publisher(
                    type(item.message), qualified(namespace, item.topic), item.qos)

    def matched(self) -> bool:
        """Whether every topic has a subscriber (e.g. the planner is up)."""
        return all(p.get_subscription_count() > 0 for p in self._publishers.values())

    def publish(self, item: BagMessage) -> None:
        self._publishers[item.topic].publish(item.message)


@dataclass(frozen=True)
class Received:
    """A recorded message and when it arrived (``time.monotonic()`` and wall ns)."""

    topic: str
    monotonic: float
    stamp_ns: int
    message: object


RECORD_DEPTH = 100  # reader history of a Recorder's subscriptions


class Recorder:
    """Record messages of topics (under a namespace), thread-safe, for checks and bags."""

    def __init__(self, node: Node, topics: dict[str, tuple[type, QoSProfile]],
                 namespace: str = '') -> None:
        self._lock = threading.Lock()
        self._received: list[Received] = []
        self._qos = {topic: qos for topic, (_, qos) in topics.items()}  # as offered, for bags
        self.subscriptions = [
            node.create_subscription(kind, qualified(namespace, topic), self._keeper(topic),
                                     _recording(qos))
            for topic, (kind, qos) in topics.items()]

    def _keeper(self, topic: str) -> Callable[[object], None]:
        def keep(message: object) -> None:
            item = Received(topic, time.monotonic(), time.time_ns(), message)
            with self._lock:
                self._received.append(item)
        return keep

    def received(self, topic: str | None = None) -> list[Received]:
        with self._lock:
            return [r for r in self._received if topic is None or r.topic == topic]

    def matched(self) -> bool:
        """Whether every recorded topic has a publisher."""
        return all(s.get_publisher_count() > 0 for s in self.subscriptions)

    def write(self, path: str | Path) -> Path:
        """Write everything received to a bag, stamped with the wall time of receipt."""
        return write_bag(path, (BagMessage(r.topic, r.stamp_ns, r.message, self._qos[r.topic])
                                for r in self.received()))


def _recording(qos: QoSProfile) -> QoSProfile:
    """
    Return the offered profile with a deep reader queue (matches any depth offered).

    A depth-1 reader overwrites a latched topic's message when the next arrives
    before the executor took it: back-to-back plans lost their waypoints so.
    """
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(qos.depth, RECORD_DEPTH),
                      reliability=qos.reliability, durability=qos.durability)


def wait_until(condition: Callable[[], bool], timeout: float, interval: float = 0.02) -> bool:
    """Poll ``condition`` until it holds or ``timeout`` seconds pass; return whether it held."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(interval)
    return True


def write_gauge_bag(path: str | Path, sites: int = 14, rate: float = 1.3,
                    capacity: float = 500.0, seed: int = 0, stand_wh: float = 0.0,
                    area: float = 40.0, namespace: str = '/robot1') -> Path:
    """
    Write the bag of a robot visiting ``sites`` sites, its battery gauge read every 0.5 m.

    The sites lie uniformly in an ``area`` m square, visited in order from the
    origin and back.  The robot spends ``rate`` Wh/m (kappa 0.5: each leg one
    draw, spent evenly along it) from 80 % of a ``capacity`` Wh battery whose
    gauge publishes a percentage quantized to 0.1 %; at each site it stands for
    5 readings, spending ``stand_wh`` in all.  A calibration bag of known truth,
    for ``nco2-calibrate``'s tests and the README's example.
    """
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import BatteryState
    from visualization_msgs.msg import Marker, MarkerArray

    from nco2_ros.ros.qos import BATTERY_QOS, POSE_QOS, SITES_QOS

    rng = np.random.default_rng(seed)
    points = rng.uniform(0.0, area, (sites, 2))
    markers = []
    for i, (x, y) in enumerate(points):
        marker = Marker(ns='site', id=i, text='1')
        marker.header.frame_id = 'map'
        marker.pose.position.x, marker.pose.position.y = float(x), float(y)
        markers.append(marker)
    messages = [BagMessage('/sample_sites', 1, MarkerArray(markers=markers), SITES_QOS)]
    here, energy, stamp = np.zeros(2), 0.8 * capacity, 2
    pose = PoseStamped()

    def read(energy: float) -> None:
        nonlocal stamp
        reading = BatteryState(present=True, charge=math.nan, voltage=math.nan,
                               percentage=round(energy / capacity, 3))
        messages.extend([BagMessage(f'{namespace}/robot_pose', stamp, pose, POSE_QOS),
                         BagMessage(f'{namespace}/battery_status', stamp + 1, reading,
                                    BATTERY_QOS)])
        stamp += 2

    for target in [*points, np.zeros(2)]:
        length = float(np.linalg.norm(target - here))
        cost = rate * length * (0.5 + 0.5 * rng.exponential())
        steps = max(1, math.ceil(length / 0.5))
        for step in range(1, steps + 1):
            energy -= cost / steps
            pose = PoseStamped()
            pose.header.frame_id = 'map'
            pose.pose.position.x, pose.pose.position.y = map(
                float, here + (target - here) * step / steps)
            read(energy)
        here = target
        for _ in range(5 if stand_wh and target.any() else 0):  # not at the depot
            energy -= stand_wh / 5
            read(energy)
    return write_bag(path, messages)
