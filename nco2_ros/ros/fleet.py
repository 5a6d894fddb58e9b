"""
One planner process for a fleet: a ``PlannerNode`` per robot, sharing the sites.

``planner --ros-args -p robots:=[r1,r2,r3]`` starts one planner per robot in the
namespace ``/<robot>`` (its own ``robot_pose``, ``battery_status`` or budget,
``depot_pose``, and ``planned_path``, ``planned_waypoints``, ``planned_sites``,
``plan_status``), all reading the shared ``/sample_sites`` and ``/map``.  A
:class:`FleetClaims` keeps what every robot's published plan holds and what it
has visited: each robot plans on the sites no other robot holds or visited, so
the plans are disjoint.  A robot whose ``robot_pose`` is older than its
``max_input_age`` is dropped: its plan's sites are released and the others
replan at once (the robot rejoins with its next pose and budget update).
Each robot keeps its own chance constraint and mission ledger.  Without
``robots`` the planner is the single robot's, its topics unchanged.
"""

from __future__ import annotations

import threading
from typing import Iterable

from nco2_ros.ros.inputs import SiteKey

ROBOTS_PARAMETER = 'robots'
STALE_CHECK_PERIOD = 0.05  # seconds between a fleet member's checks of its own pose's age


class FleetClaims:
    """What each robot of a fleet holds (its published plan's sites) and visited; thread-safe."""

    def __init__(self, names: Iterable[str], namespace: str = '/') -> None:
        self.names = tuple(names)
        if not self.names or len(set(self.names)) != len(self.names):
            raise ValueError(f'robots must be distinct names, got {list(self.names)}')
        for name in self.names:
            if not name or not (name[0].isalpha() and name.replace('_', 'a').isalnum()):
                raise ValueError(f'robot name {name!r} is not a ROS name (a letter, then '
                                 'letters, digits, underscores)')
        self.namespace = namespace.rstrip('/')  # where the shared topics are
        self._lock = threading.Lock()
        self._held: dict[str, frozenset[SiteKey]] = {name: frozenset() for name in self.names}
        self._visited: dict[str, frozenset[SiteKey]] = {name: frozenset()
                                                        for name in self.names}
        self._members: dict[str, object] = {}

    def robot_namespace(self, name: str) -> str:
        return f'{self.namespace}/{name}'

    def shared_topic(self, topic: str) -> str:
        return f'{self.namespace}/{topic}'

    def join(self, name: str, member) -> None:
        """Register robot ``name``'s planner (it is triggered when another robot is dropped)."""
        with self._lock:
            self._members[name] = member

    def taken(self, name: str) -> frozenset[SiteKey]:
        """Return the sites robot ``name`` may not plan: the others' plans and visits."""
        with self._lock:
            return frozenset().union(*(self._held[other] | self._visited[other]
                                       for other in self.names if other != name))

    def hold(self, name: str, keys: Iterable[SiteKey]) -> bool:
        """
        Record ``keys`` as robot ``name``'s plan unless another robot took one meanwhile.

        Robots plan concurrently, each on what the others held when it began: a
        plan with a site another robot has since planned or visited is refused
        (False), and that robot plans again on the newer claims.
        """
        keys = frozenset(keys)
        with self._lock:
            if any(keys & (self._held[other] | self._visited[other])
                   for other in self.names if other != name):
                return False
            self._held[name] = keys
            return True

    def visit(self, name: str, keys: Iterable[SiteKey]) -> None:
        """Record the sites robot ``name`` has reached."""
        with self._lock:
            self._visited[name] = frozenset(keys)

    def release(self, name: str) -> list:
        """Drop robot ``name``'s plan's sites; return the other robots' planners if it held any."""
        with self._lock:
            held, self._held[name] = self._held[name], frozenset()
            return [member for other, member in self._members.items()
                    if other != name] if held else []
