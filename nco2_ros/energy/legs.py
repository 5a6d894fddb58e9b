"""
Energy readings and distances driven, cut into one observation per leg and per stay.

A gauge may publish at 50 Hz, quantized to 1 % of its capacity, with an error
that drifts slowly; taken one by one, such readings would count the same leg's
cost hundreds of times and make the energy model overconfident.  A leg (from
one stop to the next) is one draw of the cost model, so :class:`LegLog` keeps
the reading at the start of a leg and the distance driven since, and closes the
leg at the first reading after the robot arrives somewhere: one observation of
``(distance driven, energy spent)`` between two readings.  That reading also
opens a stay (the robot sampling or waiting at the stop), closed by the first
reading after the robot moved on: one observation of the energy a visit spends
besides travel, with the distance driven before that reading, whose travel the
energy model takes out.
"""

from __future__ import annotations

from dataclasses import dataclass
import math


@dataclass(frozen=True)
class Leg:
    """One observation of travel for the energy model."""

    distance: float  # meters driven between the two readings
    energy: float  # energy spent between them (the inputs' unit)


@dataclass(frozen=True)
class Stay:
    """One observation of a visit: energy from arriving at a site to a reading after leaving."""

    energy: float
    distance: float  # meters driven before that reading (their travel is not the visit's)


class LegLog:
    """Collect readings, distances and arrivals; hand out finished legs and stays."""

    def __init__(self, rise_tolerance: float = 0.0, depart_distance: float = 0.0) -> None:
        self.rise_tolerance = rise_tolerance  # a rise above this is a recharge, not noise
        # A stay ends once the robot drove more than this since arriving: an arrival is
        # declared within arrival_radius, before the robot stops (the node: 2 radii).
        self.depart_distance = depart_distance
        self.reset()

    def reset(self) -> None:
        """Forget the current leg (a new mission, data cleared)."""
        self.start: float | None = None  # the reading the current leg (or stay) started with
        self.distance = 0.0  # meters driven since that reading
        self.arrived_since = False  # an arrival happened since the start reading
        self.at_site = False  # that arrival was at a site (a stay follows), not the depot
        self.staying = False  # the start reading opened a stay, not a leg

    def drove(self, meters: float) -> None:
        """Add distance driven (between two poses)."""
        if math.isfinite(meters) and meters > 0.0:
            self.distance += meters

    def arrive(self, site: bool = True) -> None:
        """Mark that the robot reached a stop: a site (a stay follows) or the depot."""
        self.arrived_since = True
        self.at_site = self.at_site or site

    def read(self, energy: float) -> Leg | Stay | None:
        """
        Take an energy reading; return the leg or stay it closes, if any.

        The first reading starts a leg; the first reading after an arrival closes
        it and, at a site, opens a stay; the first reading after driving on closes
        the stay and starts the next leg (unless the robot arrived somewhere again
        first: then the reading closes a leg that includes the stay).  A rise
        beyond ``rise_tolerance`` (a recharge, a swapped battery) starts over.
        """
        if self.start is None or energy > self.start + self.rise_tolerance:
            self.reset()
            self.start = energy
            return None
        if self.staying:
            if self.distance <= self.depart_distance:
                self.arrived_since = False  # still there (another stop within reach)
                return None
            if not self.arrived_since:
                stay = Stay(self.start - energy, self.distance)
                self.reset()
                self.start = energy
                return stay
            # At the next stop before any reading on the way (a sparse gauge): one leg,
            # the stay's energy in it.
        if not self.arrived_since:
            return None
        leg = Leg(self.distance, self.start - energy)
        at_site = self.at_site
        self.reset()
        self.start, self.staying = energy, at_site
        return leg


def learn(model, observed: Leg | Stay | None) -> str | None:
    """
    Teach the energy model (``nco2_ros.energy.model.EnergyModel``) one leg or stay.

    Returns None when it learned (or ``observed`` is None), else why the
    observation was skipped: a gauge jump the likelihood cannot explain.  The
    node and the mission simulator learn through this one function.
    """
    try:
        if isinstance(observed, Stay):
            model.update_stay(observed.energy, observed.distance)
        elif isinstance(observed, Leg):
            model.update(observed.distance, observed.energy)
    except ValueError as error:
        return str(error)
    return None
