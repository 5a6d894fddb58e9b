"""
nco2_ros: N(CO)^2 planning for the Stochastic Orienteering Problem with Chance Constraints.

The planner library (everything but ``nco2_ros.ros``) never imports ROS.
"""

from nco2_ros.costs import CostModel, ShiftedExponentialCost
from nco2_ros.generate import random_problem, random_problems
from nco2_ros.problem import Problem
from nco2_ros.risk import failure_monte_carlo, failure_probability, FailureEstimate, score
from nco2_ros.solve import Result, solve, SolveParams, SolveStats
from nco2_ros.stop import FirstOf, MaxIterations, MaxRuntime, Progress
from nco2_ros.tsplib import benchmark_rewards, read_tour, read_tsplib, TsplibInstance

__all__ = [
    'CostModel', 'FailureEstimate', 'FirstOf', 'MaxIterations', 'MaxRuntime', 'Problem',
    'Progress', 'Result', 'ShiftedExponentialCost', 'SolveParams', 'SolveStats',
    'TsplibInstance', 'benchmark_rewards', 'failure_monte_carlo', 'failure_probability',
    'random_problem', 'random_problems', 'read_tour', 'read_tsplib', 'score', 'solve',
]
