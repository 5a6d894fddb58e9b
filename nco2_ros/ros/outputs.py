"""Planner data to outgoing messages: the path, its RViz markers, the status, maps."""

from __future__ import annotations

from enum import IntEnum
import json
import math
from typing import Mapping, Sequence

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point as PointMsg, PoseStamped, Quaternion
from nav_msgs.msg import OccupancyGrid, Path
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from nco2_ros.maps.occupancy import OccupancyMap
from nco2_ros.ros.inputs import Point, SiteKey

MAX_LISTED = 50  # sites listed in one status value (its count has a key of its own)

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR


class ErrorCode(IntEnum):
    """
    Why a ``plan_status`` is not a plain success: its ``error_code`` (and ``error_name``).

    In the spirit of Nav2's action error codes; the README has the table.
    """

    NONE = 0  # a plan was published (possibly with warnings in the reason)
    UNKNOWN = 1  # an internal error; the reason holds it
    NO_VALID_PATH = 2  # nothing meets the bound: returning to the depot on the least-risk route
    NO_ENERGY = 3  # no budget_samples, remaining_energy or battery_status received yet
    NO_POSE = 4  # no robot_pose received yet
    STALE_INPUT = 5  # a header stamp older than max_input_age
    MIXED_FRAMES = 6  # inputs in different frames (no transforms are used)
    TOO_MANY_SITES = 7  # more unvisited sites than max_sites
    NO_MAP = 8  # distance_source map and no map received yet
    INVALID_MAP = 9  # the map is unusable, or the robot or depot cannot be placed on it
    INVALID_INPUT = 10  # a message was refused or partly ignored (stage input)
    INVALID_PROBLEM = 11  # the data form no valid problem (e.g. distances overflow)
    BAD_STAMP = 12  # a header stamp ahead of the node clock, or older than the last accepted
    NO_SITES = 13  # a latched sample_sites publisher is matched, its sites not yet received


def site_list(keys: Sequence[SiteKey], notes: Mapping[SiteKey, str] | None = None) -> str:
    """
    Return sites as a JSON list for a status value: ``[["ns", id], ...]``.

    With ``notes``, each entry is ``["ns", id, note]`` (why unreachable, how far
    moved).  JSON because marker namespaces may hold spaces and slashes; at most
    ``MAX_LISTED`` entries, then ``"... N more"`` (the count is in its own key).
    """
    entries: list[object] = [[ns, id_] if notes is None else [ns, id_, notes[(ns, id_)]]
                             for ns, id_ in keys[:MAX_LISTED]]
    if len(keys) > MAX_LISTED:
        entries.append(f'... {len(keys) - MAX_LISTED} more')
    return json.dumps(entries)


def headings(points: Sequence[Point]) -> list[float]:
    """
    Return the yaw of each pose, facing the next pose at a different position.

    Poses after the last move keep the heading before them; a path that never
    moves faces yaw 0.
    """
    yaws: list[float | None] = [
        math.atan2(b[1] - a[1], b[0] - a[0]) if (b[0], b[1]) != (a[0], a[1]) else None
        for a, b in zip(points, points[1:])] + [None]
    ahead = None
    for i in reversed(range(len(yaws))):
        ahead = yaws[i] = yaws[i] if yaws[i] is not None else ahead
    behind = 0.0
    for i, yaw in enumerate(yaws):
        behind = yaws[i] = yaw if yaw is not None else behind
    return yaws


def yaw_quaternion(yaw: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


def path_message(frame: str, stamp: Time, points: Sequence[Point]) -> Path:
    """Build the nav_msgs/Path through ``points``, each pose facing the next."""
    header = Header(frame_id=frame, stamp=stamp)
    message = Path(header=header)
    poses = []
    for point, yaw in zip(points, headings(points)):
        # Filled in place: building sub-messages first costs twice as much (long routes).
        stamped = PoseStamped(header=header)
        position, orientation = stamped.pose.position, stamped.pose.orientation
        position.x, position.y, position.z = point
        orientation.z, orientation.w = math.sin(yaw / 2.0), math.cos(yaw / 2.0)
        poses.append(stamped)
    message.poses = poses
    return message


def occupancy_grid_message(occupancy_map: OccupancyMap, stamp: Time) -> OccupancyGrid:
    """Build the ``nav_msgs/OccupancyGrid`` of a map, as map_server publishes it."""
    height, width = occupancy_map.shape
    message = OccupancyGrid()
    message.header.frame_id = occupancy_map.frame_id
    message.header.stamp = message.info.map_load_time = stamp
    message.info.resolution = occupancy_map.resolution
    message.info.width, message.info.height = width, height
    message.info.origin.position.x, message.info.origin.position.y = occupancy_map.origin
    message.info.origin.orientation.w = 1.0
    message.data = occupancy_map.occupancy.ravel().tolist()
    return message


def plan_markers(frame: str, stamp: Time, points: Sequence[Point],
                 route: Sequence[Point] | None = None) -> MarkerArray:
    """
    Draw a plan for RViz: the route line, a numbered sphere per site, the goal.

    ``points`` are the plan's vertices (robot, sites, goal); ``route`` the line to
    draw (default: straight through the vertices).  The first marker deletes the
    previous plan's markers, whose number may differ.
    """
    header = Header(frame_id=frame, stamp=stamp)
    markers = [Marker(header=header, action=Marker.DELETEALL)]
    line = Marker(header=header, ns='plan_path', id=0, type=Marker.LINE_STRIP)
    line.pose.orientation.w = 1.0
    line.scale.x = 0.15
    line.color = ColorRGBA(r=0.1, g=0.4, b=0.9, a=1.0)
    line.points = [PointMsg(x=p[0], y=p[1], z=p[2]) for p in (route or points)]
    markers.append(line)
    for order, point in enumerate(points[1:-1], start=1):
        sphere = Marker(header=header, ns='plan_sites', id=order, type=Marker.SPHERE)
        label = Marker(header=header, ns='plan_order', id=order, type=Marker.TEXT_VIEW_FACING,
                       text=str(order))
        for marker, lift in ((sphere, 0.0), (label, 0.6)):
            marker.pose.position = PointMsg(x=point[0], y=point[1], z=point[2] + lift)
            marker.pose.orientation.w = 1.0
        sphere.scale.x = sphere.scale.y = sphere.scale.z = 0.5
        sphere.color = ColorRGBA(r=0.1, g=0.8, b=0.2, a=0.9)
        label.scale.z = 0.6
        label.color = ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0)
        markers += [sphere, label]
    goal = Marker(header=header, ns='plan_goal', id=0, type=Marker.CUBE)
    goal.pose.position = PointMsg(x=points[-1][0], y=points[-1][1], z=points[-1][2])
    goal.pose.orientation.w = 1.0
    goal.scale.x = goal.scale.y = goal.scale.z = 0.6
    goal.color = ColorRGBA(r=0.9, g=0.2, b=0.1, a=0.9)
    markers.append(goal)
    return MarkerArray(markers=markers)


def status_message(
    stamp: Time, name: str, level: bytes, summary: str, values: Mapping[str, object],
) -> DiagnosticArray:
    """Build the one-status DiagnosticArray; floats get 6 significant digits."""
    pairs = [KeyValue(key=key, value=_text(value)) for key, value in values.items()]
    status = DiagnosticStatus(level=level, name=name, message=summary, values=pairs)
    return DiagnosticArray(header=Header(stamp=stamp), status=[status])


def status_values(message: DiagnosticArray) -> dict[str, str]:
    """Return the key-value pairs of the first status (for tests, the demo, the benchmark)."""
    return {pair.key: pair.value for pair in message.status[0].values}


def _text(value: object) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return f'{value:.6g}'
    return str(value)
