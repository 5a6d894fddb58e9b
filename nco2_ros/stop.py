"""
Stopping rules for the planner's improvement loop.

A rule looks at the loop's progress and says whether to stop.  Rules are
immutable, so one rule object can be reused for many ``solve`` calls; the
loop always completes its first iteration, which makes every rule anytime.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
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
