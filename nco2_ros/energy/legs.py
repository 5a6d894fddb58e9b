"""
Energy readings and distances driven, cut into one observation per leg.

A gauge may publish at 50 Hz, quantized to 1 % of its capacity, with an error
that drifts slowly; taken one by one, such readings would count the same leg's
cost hundreds of times and make the energy model overconfident.  A leg (from
one stop to the next) is one draw of the cost model, so :class:`LegLog` keeps
the reading at the start of a leg and the distance driven since, and closes the
leg at the first reading after the robot arrives somewhere: one observation of
``(distance driven, energy spent)`` between two readings.
"""

from __future__ import annotations

from dataclasses import dataclass
import math


@dataclass(frozen=True)
class Leg:
    """One observation for the energy model."""

    distance: float  # meters driven between the two readings
    energy: float  # energy spent between them (the inputs' unit)


class LegLog:
    """Collect readings, distances and arrivals; hand out finished legs."""

    def __init__(self, rise_tolerance: float = 0.0) -> None:
        self.rise_tolerance = rise_tolerance  # a rise above this is a recharge, not noise
        self.reset()

    def reset(self) -> None:
        """Forget the current leg (a new mission, data cleared)."""
        self.start: float | None = None  # the reading the current leg started with
        self.distance = 0.0  # meters driven since that reading
        self.arrived_since = False  # an arrival happened since the start reading

    def drove(self, meters: float) -> None:
        """Add distance driven (between two poses)."""
        if math.isfinite(meters) and meters > 0.0:
            self.distance += meters

    def arrive(self) -> None:
        """Mark that the robot reached a stop (a site or the depot)."""
        self.arrived_since = True

    def read(self, energy: float) -> Leg | None:
        """
        Take an energy reading; return the leg it closes, if any.

        The first reading starts a leg; the first reading after an arrival closes
        it and starts the next.  A rise beyond ``rise_tolerance`` (a recharge, a
        swapped battery) starts over.
        """
        if self.start is None or energy > self.start + self.rise_tolerance:
            self.reset()
            self.start = energy
            return None
        if not self.arrived_since:
            return None
        leg = Leg(self.distance, self.start - energy)
        self.reset()
        self.start = energy
        return leg
