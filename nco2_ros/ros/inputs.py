"""
Incoming messages to planner data: sample sites, energy, poses, the map.

Every function here is pure or works on a small state object, so the checks of
bad input are unit-testable without a running node.  Problems are reported as
strings (for the log and ``plan_status``) or :class:`InputError`, never by
crashing.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Sequence

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
import numpy as np
from rclpy.time import Time as RosTime
from sensor_msgs.msg import BatteryState
from visualization_msgs.msg import Marker

from nco2_ros.maps.occupancy import MapError, OccupancyMap

SiteKey = tuple[str, int]  # (ns, id): a marker's identity, as RViz keys them
Point = tuple[float, float, float]

# Each distinct budget sample costs the exact failure check one matrix exponential.
MAX_BUDGET_SAMPLES = 1000
# Seconds a header stamp may lead the node clock: the clocks of two computers disagree.
FUTURE_TOLERANCE = 1.0


class InputError(ValueError):
    """A message that cannot be used; the text says why."""


@dataclass(frozen=True)
class Site:
    """A sample site; ``reward`` None means the marker text held no usable reward."""

    point: Point
    reward: float | None


def reward_from_text(text: str) -> float | None:
    """Return ``float(text)`` when it is a finite number >= 0, else None."""
    try:
        value = float(text)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) and value >= 0.0 else None


def key_text(key: SiteKey) -> str:
    return f'{key[0]}/{key[1]}'


class SiteTable:
    """
    The sample sites as RViz would accumulate the markers, plus the visited ones.

    ``ADD``/``MODIFY`` upsert a site, ``DELETE`` removes one, ``DELETEALL``
    clears all of them (RViz 2 ignores the namespace there, so this does too).
    The table has one frame, set by the first marker added while it is empty;
    markers in another frame are refused, since no transform is available.
    Visited sites stay in the table but are left out of plans until deleted.
    """

    def __init__(self) -> None:
        self.sites: dict[SiteKey, Site] = {}
        self.visited: set[SiteKey] = set()
        self.frame: str | None = None

    def apply(self, markers: Sequence[Marker]) -> list[str]:
        """Apply a MarkerArray's markers in order; return the problems found."""
        if not markers:
            return ['sample_sites message holds no markers; sites unchanged']
        no_reward: list[str] = []
        foreign: dict[str, int] = {}
        bad_position: list[str] = []
        bad_action: list[str] = []
        frameless: list[str] = []
        for marker in markers:
            key = (marker.ns, int(marker.id))
            if marker.action == Marker.DELETEALL:
                self.clear()
            elif marker.action == Marker.DELETE:
                self.sites.pop(key, None)
                self.visited.discard(key)
            elif marker.action != Marker.ADD:
                bad_action.append(f'{key_text(key)} (action {marker.action})')
            elif not marker.header.frame_id:
                frameless.append(key_text(key))
            elif self.sites and marker.header.frame_id != self.frame:
                foreign[marker.header.frame_id] = foreign.get(marker.header.frame_id, 0) + 1
            else:
                position = marker.pose.position
                point = (float(position.x), float(position.y), float(position.z))
                if not all(math.isfinite(v) for v in point):
                    bad_position.append(key_text(key))
                    continue
                reward = reward_from_text(marker.text)
                if reward is None:
                    no_reward.append(key_text(key))
                self.frame = marker.header.frame_id
                self.sites[key] = Site(point, reward)
        if not self.sites:
            self.frame = None
        problems = []
        if no_reward:
            problems.append(f'{len(no_reward)} marker(s) without a finite reward >= 0 in text '
                            f'({_some(no_reward)}): default_reward used')
        for frame, count in foreign.items():
            problems.append(f'mixed frames: {count} marker(s) in frame {frame!r} refused, '
                            f'the sites are in {self.frame!r}')
        if bad_position:
            problems.append(f'{len(bad_position)} marker(s) with a non-finite position refused '
                            f'({_some(bad_position)})')
        if frameless:
            problems.append(f'{len(frameless)} marker(s) with an empty header.frame_id refused '
                            f'({_some(frameless)})')
        if bad_action:
            problems.append(f'marker(s) with an unknown action ignored ({_some(bad_action)})')
        return problems

    def clear(self) -> None:
        self.sites.clear()
        self.visited.clear()
        self.frame = None

    def mark_visited(self, point: Point, radius: float) -> list[SiteKey]:
        """Mark the sites within ``radius`` (in the plane) of ``point``; return the new ones."""
        reached = sorted(
            key for key, site in self.sites.items()
            if key not in self.visited
            and math.hypot(site.point[0] - point[0], site.point[1] - point[1]) <= radius)
        self.visited.update(reached)
        return reached

    def unvisited(self, default_reward: float) -> tuple[tuple[SiteKey, Point, float], ...]:
        """Return the sites still to visit, sorted by key so plans are reproducible."""
        return tuple(
            (key, site.point, default_reward if site.reward is None else site.reward)
            for key, site in sorted(self.sites.items()) if key not in self.visited)


def _some(items: Sequence[str], shown: int = 5) -> str:
    head = ', '.join(items[:shown])
    return head + (f', ... {len(items) - shown} more' if len(items) > shown else '')


def energy_samples(values: Sequence[float], source: str) -> np.ndarray:
    """
    Check remaining-energy samples: 1 to MAX_BUDGET_SAMPLES, finite, >= 0.

    Zero is a real reading (an empty battery): it must send the robot home, not be
    refused and leave it following its sampling plan.
    """
    energy = np.asarray(values, dtype=np.float64).ravel()
    if energy.size == 0:
        raise InputError(f'{source} holds no energy samples')
    if energy.size > MAX_BUDGET_SAMPLES:
        raise InputError(f'{source} holds {energy.size} samples, more than '
                         f'{MAX_BUDGET_SAMPLES}')
    if not np.all(np.isfinite(energy)):
        raise InputError(f'{source} holds non-finite energy (NaN or inf)')
    if np.any(energy < 0.0):
        raise InputError(f'{source} holds energy < 0 (min {energy.min():g})')
    return energy


def battery_energy(message: BatteryState, capacity_wh: float) -> float:
    """
    Return the remaining energy in Wh of a ``sensor_msgs/BatteryState``.

    ``charge`` (Ah) x ``voltage`` (V) when both are known (BatteryState uses
    NaN for unknown fields), else ``percentage`` (0..1) x ``capacity_wh``.
    """
    if not message.present:
        raise InputError('battery_status: present is false (no battery)')
    charge, voltage, percentage = (float(message.charge), float(message.voltage),
                                   float(message.percentage))
    for name, value in (('charge', charge), ('voltage', voltage), ('percentage', percentage)):
        if math.isinf(value) or value < 0.0:
            raise InputError(f'battery_status: {name} is {value:g}')
    if not math.isnan(percentage) and percentage > 1.0:
        raise InputError(f'battery_status: percentage {percentage:g} > 1 (BatteryState '
                         'percentage is 0..1)')
    if not (math.isnan(charge) or math.isnan(voltage)):
        return charge * voltage
    if not math.isnan(percentage) and capacity_wh > 0.0:
        return percentage * capacity_wh
    unknown = ', '.join(name for name, value in (
        ('charge', charge), ('voltage', voltage), ('percentage', percentage))
        if math.isnan(value))
    need = ('' if capacity_wh > 0.0 or math.isnan(percentage)
            else '; set battery_capacity_wh to use percentage')
    raise InputError(f'battery_status: energy unknown ({unknown} NaN){need}')


def stale(stamp: Time, now_ns: int, max_age: float, source: str) -> str | None:
    """Return why a message is too old for ``max_age`` seconds (0: no limit), or None."""
    if max_age <= 0.0:
        return None
    age = (now_ns - RosTime.from_msg(stamp).nanoseconds) * 1e-9  # negative: ahead
    if age <= max_age:
        return None
    if stamp.sec == 0 and stamp.nanosec == 0:
        return f'stale input: {source} has no header stamp (max_input_age {max_age:g} s)'
    return f'stale input: {source} is {age:.3g} s old, more than max_input_age {max_age:g} s'


def misstamped(stamp: Time, now_ns: int, source: str, last: Time | None) -> str | None:
    """
    Return why a stamp cannot be trusted, or None.

    A stamp more than ``FUTURE_TOLERANCE`` ahead of the node clock would never go
    stale; one older than the last accepted message of its stream is a late
    delivery whose data is older than what is known (an older battery reading
    would look like a recharge).  Zero stamps (unstamped) pass: ``stale`` decides.
    """
    stamp_ns = RosTime.from_msg(stamp).nanoseconds
    if stamp_ns == 0:
        return None
    ahead = (stamp_ns - now_ns) * 1e-9
    if ahead > FUTURE_TOLERANCE:
        return (f'future stamp: {source} is stamped {ahead:.3g} s ahead of the node clock '
                f'(more than {FUTURE_TOLERANCE:g} s)')
    if last is not None:
        behind = (RosTime.from_msg(last).nanoseconds - stamp_ns) * 1e-9
        if behind > 0.0:
            return (f'out of order: {source} is stamped {behind:.3g} s before the last one '
                    'accepted')
    return None


def pose_point(message: PoseStamped, source: str) -> tuple[str, Point]:
    """Return the frame and position of a pose, or raise InputError if unusable."""
    if not message.header.frame_id:
        raise InputError(f'{source} has an empty header.frame_id')
    position = message.pose.position
    point = (float(position.x), float(position.y), float(position.z))
    if not all(math.isfinite(v) for v in point):
        raise InputError(f'{source} has a non-finite position {point}')
    return message.header.frame_id, point


def occupancy_map(message) -> OccupancyMap:
    """Turn a ``nav_msgs/OccupancyGrid`` into the library's map (InputError if unusable)."""
    info = message.info
    origin = info.origin
    orientation = origin.orientation
    quaternion = (orientation.x, orientation.y, orientation.z, orientation.w)
    if not all(math.isfinite(v) for v in quaternion):
        raise InputError(f'map: non-finite origin orientation {quaternion}')
    # Rotated maps would need a transform of every point: refused, as by most of Nav2.
    if abs(orientation.x) + abs(orientation.y) + abs(orientation.z) > 1e-6:
        raise InputError('map: a rotated origin (yaw != 0) is not supported')
    if not message.header.frame_id:
        raise InputError('map: empty header.frame_id')
    try:
        return OccupancyMap.from_flat(
            np.asarray(message.data, dtype=np.int8), int(info.width), int(info.height),
            float(info.resolution), (float(origin.position.x), float(origin.position.y)),
            message.header.frame_id)
    except MapError as error:
        raise InputError(f'map: {error}') from None
