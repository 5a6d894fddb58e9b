"""
nco2_ros: N(CO)^2 planning for the Stochastic Orienteering Problem with Chance Constraints.

The planner library (everything but ``nco2_ros.ros``) never imports ROS.  Its
layers are folders, bottom up: ``core``, ``maps``, ``instances``, ``energy``,
``search``, ``heatmap``, ``solver``, ``mission``, ``cli``; ``ros`` sits on top.
"""

from nco2_ros.core.costs import CostModel, MixtureCost, ShiftedExponentialCost
from nco2_ros.core.problem import Problem
from nco2_ros.core.risk import failure_monte_carlo, failure_probability, FailureEstimate, score
from nco2_ros.core.stop import FirstOf, MaxIterations, MaxRuntime, Progress
from nco2_ros.instances.generate import random_problem, random_problems
from nco2_ros.instances.tsplib import benchmark_rewards, read_tour, read_tsplib, TsplibInstance
from nco2_ros.solver.solve import Result, solve, SolveParams, SolveStats, warm_up
from nco2_ros.solver.team import solve_team, Team, TeamParams, TeamResult

__all__ = [
    'CostModel', 'FailureEstimate', 'FirstOf', 'MaxIterations', 'MaxRuntime', 'MixtureCost',
    'Problem', 'Progress', 'Result', 'ShiftedExponentialCost', 'SolveParams', 'SolveStats',
    'Team', 'TeamParams', 'TeamResult', 'TsplibInstance', 'benchmark_rewards',
    'failure_monte_carlo', 'failure_probability', 'random_problem', 'random_problems',
    'read_tour', 'read_tsplib', 'score', 'solve', 'solve_team', 'warm_up',
]
