"""The header-stamp checks of the planner's inputs: fresh, not ahead of the clock, in order."""

from __future__ import annotations

from builtin_interfaces.msg import Time

from nco2_ros.ros.inputs import misstamped, stale
from nco2_ros.ros.outputs import ErrorCode


class StampCheck:
    """The newest accepted stamp of each input stream, and the checks of a new one."""

    def __init__(self, lock) -> None:
        """Start with no stamps; ``lock`` (the node's) guards them."""
        self._lock = lock
        self._last: dict[str, Time] = {}  # source -> stamp of its newest accepted
        self._clock_seen = 0  # node clock at the latest check (ns)

    def problem(self, stamp: Time, now_ns: int, max_age: float,
                source: str) -> tuple[str, ErrorCode] | None:
        """Return why a message's stamp is unusable, with its error code; None if usable."""
        with self._lock:
            if now_ns < self._clock_seen:  # the clock jumped back (a restarted bag, sim time)
                self._last.clear()
            self._clock_seen = now_ns
            last = self._last.get(source)
        reason = stale(stamp, now_ns, max_age, source)
        code = ErrorCode.STALE_INPUT
        if reason is None:
            reason, code = misstamped(stamp, now_ns, source, last), ErrorCode.BAD_STAMP
        return None if reason is None else (reason, code)

    def accept(self, stamp: Time, source: str) -> None:
        """Keep ``stamp`` as its stream's newest: an older one is out of order from now on."""
        with self._lock:
            self._last[source] = stamp
