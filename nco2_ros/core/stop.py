"""
Stopping rules for the planner's improvement loop.

A rule looks at the loop's progress and says whether to stop.  Rules are
immutable, so one rule object can be reused for many ``solve`` calls.  Loops
check a rule between iterations; a rule with a time limit (:func:`time_limit`)
also becomes a :class:`Deadline` that long work checks inside an iteration
(walk steps, descents, re-checks), so a solve returns within the limit.
Without a time limit a loop completes its first iteration.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
import time
from typing import Protocol


@dataclass(frozen=True)
class Progress:
    """What the loop has done so far."""

    iterations: int  # completed iterations
    elapsed: float  # seconds since the loop started


class StoppingCriterion(Protocol):
    def __call__(self, progress: Progress) -> bool:
        """Return True to stop after the iteration just completed."""


@dataclass(frozen=True)
class MaxIterations:
    """Stop after ``iterations`` iterations."""

    iterations: int

    def __post_init__(self) -> None:
        if self.iterations < 1:
            raise ValueError(f'iterations must be >= 1, got {self.iterations}')

    def __call__(self, progress: Progress) -> bool:
        return progress.iterations >= self.iterations


@dataclass(frozen=True)
class MaxRuntime:
    """Stop once ``seconds`` of wall time have passed."""

    seconds: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.seconds) and self.seconds >= 0.0):
            raise ValueError(f'seconds must be finite and >= 0, got {self.seconds}')

    def __call__(self, progress: Progress) -> bool:
        return progress.elapsed >= self.seconds


@dataclass(frozen=True)
class FirstOf:
    """Stop as soon as any of the given rules says so."""

    criteria: tuple[StoppingCriterion, ...]

    def __init__(self, *criteria: StoppingCriterion) -> None:
        if not criteria:
            raise ValueError('FirstOf needs at least one criterion')
        object.__setattr__(self, 'criteria', tuple(criteria))

    def __call__(self, progress: Progress) -> bool:
        return any(criterion(progress) for criterion in self.criteria)


def time_limit(stop: StoppingCriterion | None) -> float | None:
    """
    Return the seconds ``stop`` allows at most, or None when it sets no time limit.

    ``MaxRuntime`` sets one, ``FirstOf`` the least of its rules'; any other rule
    may say its own with a ``time_limit()`` method.
    """
    if stop is None:
        return None
    if isinstance(stop, MaxRuntime):
        return stop.seconds
    if isinstance(stop, FirstOf):
        limits = [limit for limit in map(time_limit, stop.criteria) if limit is not None]
        return min(limits) if limits else None
    own = getattr(stop, 'time_limit', None)
    return own() if callable(own) else None


class Deadline:
    """The moment a time limit runs out, on ``time.perf_counter``'s clock (default: never)."""

    def __init__(self, at: float = math.inf) -> None:
        self.at = at

    @classmethod
    def of(cls, stop: StoppingCriterion | None, started: float) -> Deadline:
        """Return the deadline of ``stop`` for work that began at ``started``."""
        limit = time_limit(stop)
        return cls(math.inf if limit is None else started + limit)

    @property
    def bounded(self) -> bool:
        return math.isfinite(self.at)

    def left(self) -> float:
        """Return the seconds to go: infinite without a limit, negative once past."""
        return self.at - time.perf_counter() if self.bounded else math.inf

    def passed(self) -> bool:
        return self.bounded and time.perf_counter() >= self.at
