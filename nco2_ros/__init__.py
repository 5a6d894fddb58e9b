"""
nco2_ros: N(CO)^2 planning for the Stochastic Orienteering Problem with Chance Constraints.

The planner library (everything but ``nco2_ros.ros``) never imports ROS.  Its
layers are folders, bottom up: ``core``, ``maps``, ``instances``, ``energy``,
``search``, ``heatmap``, ``solver``, ``mission``, ``cli``; ``ros`` sits on top.

The public API below is imported on first use (PEP 562), so that importing a
submodule, e.g. a command line's parser for ``--help``, does not import torch.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

# Each public name -> the module that defines it.
_EXPORTS = {
    'CostModel': 'nco2_ros.core.costs', 'DeterministicCost': 'nco2_ros.core.costs',
    'MixtureCost': 'nco2_ros.core.costs',
    'ShiftedExponentialCost': 'nco2_ros.core.costs',
    'Problem': 'nco2_ros.core.problem',
    'failure_monte_carlo': 'nco2_ros.core.risk', 'failure_probability': 'nco2_ros.core.risk',
    'FailureEstimate': 'nco2_ros.core.risk', 'score': 'nco2_ros.core.risk',
    'FirstOf': 'nco2_ros.core.stop', 'MaxIterations': 'nco2_ros.core.stop',
    'MaxRuntime': 'nco2_ros.core.stop', 'Progress': 'nco2_ros.core.stop',
    'random_problem': 'nco2_ros.instances.generate',
    'random_problems': 'nco2_ros.instances.generate',
    'benchmark_rewards': 'nco2_ros.instances.tsplib', 'read_tour': 'nco2_ros.instances.tsplib',
    'read_tsplib': 'nco2_ros.instances.tsplib', 'TsplibInstance': 'nco2_ros.instances.tsplib',
    'Result': 'nco2_ros.solver.solve', 'solve': 'nco2_ros.solver.solve',
    'SolveParams': 'nco2_ros.solver.solve', 'SolveStats': 'nco2_ros.solver.solve',
    'warm_up': 'nco2_ros.solver.solve',
    'solve_team': 'nco2_ros.solver.team', 'Team': 'nco2_ros.solver.team',
    'TeamParams': 'nco2_ros.solver.team', 'TeamResult': 'nco2_ros.solver.team',
}

__all__ = sorted(_EXPORTS, key=lambda name: (name[0].islower(), name))

if TYPE_CHECKING:
    from nco2_ros.core.costs import (CostModel, DeterministicCost, MixtureCost,  # noqa: F401
                                     ShiftedExponentialCost)
    from nco2_ros.core.problem import Problem  # noqa: F401
    from nco2_ros.core.risk import (failure_monte_carlo, failure_probability,  # noqa: F401
                                    FailureEstimate, score)
    from nco2_ros.core.stop import FirstOf, MaxIterations, MaxRuntime, Progress  # noqa: F401
    from nco2_ros.instances.generate import random_problem, random_problems  # noqa: F401
    from nco2_ros.instances.tsplib import (benchmark_rewards, read_tour,  # noqa: F401
                                           read_tsplib, TsplibInstance)
    from nco2_ros.solver.solve import (Result, solve, SolveParams, SolveStats,  # noqa: F401
                                       warm_up)
    from nco2_ros.solver.team import solve_team, Team, TeamParams, TeamResult  # noqa: F401


def __getattr__(name: str) -> object:
    """Import a public name's module on first use (``nco2_ros.solve``, ...)."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
