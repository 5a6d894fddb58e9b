"""The planner's outputs: its lifecycle publishers of the plan and of its status."""

from __future__ import annotations

from typing import Mapping, Sequence

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Path
from rclpy.lifecycle import LifecycleNode
from visualization_msgs.msg import MarkerArray

from nco2_ros.ros.inputs import Point
from nco2_ros.ros.outputs import path_message, plan_markers, status_message
from nco2_ros.ros.qos import LATCHED, STATUS_QOS


class PlanPublishers:
    """``planned_path``, ``planned_waypoints``, ``planned_sites`` and ``plan_status``."""

    def __init__(self, node: LifecycleNode) -> None:
        """Create the publishers on ``node`` (they publish while it is active)."""
        self._node = node
        self._path = node.create_lifecycle_publisher(Path, 'planned_path', LATCHED)
        self._waypoints = node.create_lifecycle_publisher(Path, 'planned_waypoints', LATCHED)
        self._markers = node.create_lifecycle_publisher(MarkerArray, 'planned_sites', LATCHED)
        self._status = node.create_lifecycle_publisher(DiagnosticArray, 'plan_status',
                                                       STATUS_QOS)

    def publish_plan(self, frame: str, route: Sequence[Point], stops: Sequence[Point],
                     points: Sequence[Point]) -> None:
        """Publish a plan: its route, its stops and the markers of its vertices and route."""
        stamp = self._node.get_clock().now().to_msg()
        self._path.publish(path_message(frame, stamp, route))
        self._waypoints.publish(path_message(frame, stamp, stops))
        self._markers.publish(plan_markers(frame, stamp, points, route))

    def publish_status(self, name: str, level: bytes, summary: str,
                       values: Mapping[str, object]) -> None:
        """Publish a ``plan_status``, stamped now."""
        self._status.publish(status_message(self._node.get_clock().now().to_msg(), name, level,
                                            summary, values))

    def destroy(self) -> None:
        """Destroy the publishers (cleanup)."""
        for publisher in (self._path, self._waypoints, self._markers, self._status):
            self._node.destroy_lifecycle_publisher(publisher)
