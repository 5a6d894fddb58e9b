"""
What the command lines share: their parser, the fleet options and the problems they load.

``OneLineParser`` prints one-line errors (exit status 2) and every default in
``--help``; ``tsplib_problem``, ``team_problem`` and ``map_problem`` build what
the TSPLIB, fleet and map options describe; ``flag_names`` words a library's
error with the flags the user typed.  (``--workers`` / ``--ray`` live with the
worker pool: ``nco2_ros.mission.parallel.add_arguments``.)
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
import re
import time
from typing import Mapping, NoReturn, TYPE_CHECKING

# Light: the parsers' choices without the library (test_cli_help checks --help loads no torch).
from nco2_ros.core.choices import MAX_MAP_CELLS, OBJECTIVES, TEAM_METHODS  # noqa: F401
from nco2_ros.core.choices import METHODS as SOLVE_METHODS  # noqa: F401

if TYPE_CHECKING:  # the library (numpy, scipy, torch) is imported by what reads it, not here
    import numpy as np

    from nco2_ros.core.costs import CostModel
    from nco2_ros.core.problem import Problem
    from nco2_ros.core.stop import StoppingCriterion
    from nco2_ros.instances.oplib import OplibInstance, TopInstance
    from nco2_ros.instances.tsplib import TsplibInstance
    from nco2_ros.maps.instance import MapInstance
    from nco2_ros.solver.team import Team


# The library's names of what a flag sets (SolveParams and Problem fields, MissionSettings
# fields by their group) -> the flag.
FLAGS = {
    'num_rollouts': '--rollouts', 'num_samples': '--samples',
    'active_search_iterations': '--as-iters', 'active_search_lr': '--as-lr',
    'milp_samples': '--milp-samples', 'milp_alpha': '--milp-alpha', 'p_f': '--pf',
    'estimator.noise': '--estimate-noise', 'estimator.persistence': '--estimate-persistence',
    'risk.risk_margin': '--risk-margin', 'risk.max_plan_risk': '--max-plan-risk',
    'world.energy_scale': '--true-energy-scale', 'world.kappa': '--true-kappa',
    'world.from_prior': '--true-from-prior', 'world.site_energy': '--true-site-energy',
    'learning.site_energy': '--site-energy', 'learning.calibration_file': '--calibration-file',
    'learning.learn_energy_model': '--learn-energy',
    'gauge.every': '--gauge-every', 'gauge.quantum': '--gauge-quantum',
    'gauge.noise': '--gauge-noise', 'gauge.correlation': '--gauge-correlation',
    'gauge.energy_uncertainty': '--gauge-uncertainty',
}
# Plain words are flags only as a message's subject ("start = 99 is not a vertex ...").
SUBJECT_FLAGS = {'start': '--start', 'goal': '--goal', 'budget': '--budget',
                 'alpha': '--milp-alpha'}


class DefaultsHelpFormatter(argparse.HelpFormatter):
    """Help that ends each option with its default, unless there is none or it says it."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ''
        said = re.search(r'\bdefault\b', text)  # "(default: last)", not "default_rng"
        if (action.option_strings and action.nargs != 0 and not said
                and action.default is not None and action.default is not argparse.SUPPRESS):
            return f'{text} (default: %(default)s)'
        return action.help


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line and exit status 2; --help shows defaults."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault('formatter_class', DefaultsHelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        self.exit(2, f'{self.prog}: error: {message}\n')


def flag_names(error: Exception, flags: Mapping[str, str] = FLAGS) -> str:
    """Return ``error``'s message, one line, with the library's field names as their flags."""
    message = ' '.join(str(error).split())
    names = '|'.join(sorted(map(re.escape, flags), key=len, reverse=True))
    message = re.sub(rf'(?<![\w.-])({names})(?![\w-])', lambda m: flags[m.group(1)], message)
    subject = re.match(r'(\w+)\b', message)
    if subject and subject.group(1) in SUBJECT_FLAGS:
        message = SUBJECT_FLAGS[subject.group(1)] + message[subject.end():]
    return message


def add_fleet_arguments(parser: argparse.ArgumentParser) -> argparse._ArgumentGroup:
    """Add ``--robots``, ``--starts``, ``--goals`` and ``--budgets`` (read by team_problem)."""
    team = parser.add_argument_group('a fleet (--tsplib): K robots share the sites')
    team.add_argument('--robots', type=int, default=1,
                      help='robots on one set of sites (each within --pf; default 1)')
    team.add_argument('--starts', help='comma-separated start vertex per robot '
                                       '(default 0..K-1)')
    team.add_argument('--goals', help='comma-separated goal vertex per robot (default: the '
                                      'starts, each robot back to its depot)')
    team.add_argument('--budgets', help='comma-separated budget per robot (default: --budget '
                                        'or the tour-derived one, for each)')
    return team


def is_fleet(args: argparse.Namespace) -> bool:
    """Return whether the fleet options ask for a team (``--robots`` > 1 or per-robot lists)."""
    return bool(args.robots != 1 or args.starts or args.goals or args.budgets)


def read_budget(args: argparse.Namespace,
                instance: TsplibInstance | None = None) -> np.ndarray | float:
    """Return ``--budget``, the ``--budget-samples``, or half the optimal tour beside the .tsp."""
    import numpy as np

    from nco2_ros.instances.tsplib import number_lines, read_tour

    if args.budget is not None:
        return args.budget
    if args.budget_samples is not None:
        samples = [value for _, numbers in number_lines(args.budget_samples,
                                                        'budget samples must be numbers')
                   for value in numbers]
        if not samples:
            raise ValueError(f'{args.budget_samples}: no budget samples')
        return np.array(samples, dtype=np.float64)
    tour_file = args.tsplib.with_suffix('.opt.tour')
    if not tour_file.exists():
        raise ValueError(f'--budget is required: no {tour_file.name} beside {args.tsplib} to '
                         'derive it')
    return float(instance.tour_length(read_tour(tour_file)) // 2)


def stopping_rule(args: argparse.Namespace) -> StoppingCriterion | None:
    """Return the stopping rule of ``--iterations`` and ``--time-limit`` for ``--method``."""
    from nco2_ros.core.stop import FirstOf, MaxIterations, MaxRuntime

    if args.iterations < 1:
        raise ValueError(f'--iterations must be >= 1, got {args.iterations}')
    if args.time_limit is not None and not (math.isfinite(args.time_limit)
                                            and args.time_limit >= 0):
        raise ValueError(f'--time-limit must be finite and >= 0, got {args.time_limit}')
    # nco2 with --as-iters runs that many active-search iterations (--time-limit may end
    # them sooner); without, --iterations counts its walks.  milp has only a time limit.
    counted = (args.method in ('baseline', 'local', 'guided')
               or (args.method == 'nco2' and args.as_iters == 0))
    iterations = MaxIterations(args.iterations) if counted else None
    runtime = MaxRuntime(args.time_limit) if args.time_limit is not None else None
    rules = [rule for rule in (iterations, runtime) if rule is not None]
    return FirstOf(*rules) if rules else None


def tsplib_problem(args: argparse.Namespace) -> Problem:
    """Build the problem the TSPLIB options describe (file, budget, rewards, ends, kappa)."""
    from nco2_ros.instances.tsplib import benchmark_rewards, read_rewards, read_tsplib

    tsp = read_tsplib(args.tsplib)
    n = tsp.num_vertices
    rewards = (read_rewards(args.rewards_file, n) if args.rewards_file is not None
               else benchmark_rewards(n, args.rewards_seed))
    return tsp.to_problem(rewards, read_budget(args, tsp), args.pf, start=args.start,
                          goal=args.goal, cost_model=edge_cost(args),
                          integer=bool(getattr(args, 'integer_distances', False)))


def edge_cost(args: argparse.Namespace, default_kappa: float = 0.5) -> CostModel:
    """
    Return the cost model of ``--kappa``: 1 is ``DeterministicCost`` (the plain length).

    ``--kappa`` in [0, 1) is the paper's shifted exponential; not given (None), it
    is ``default_kappa`` (1 for the deterministic benchmarks, --oplib and --top).
    """
    from nco2_ros.core.costs import DeterministicCost, ShiftedExponentialCost

    kappa = default_kappa if args.kappa is None else args.kappa
    if not (math.isfinite(kappa) and 0.0 <= kappa <= 1.0):
        raise ValueError(f'--kappa must be in [0, 1] (1: deterministic costs), got {kappa!r}')
    return DeterministicCost() if kappa == 1.0 else ShiftedExponentialCost(kappa)


def oplib_problem(args: argparse.Namespace) -> tuple[OplibInstance, Problem]:
    """
    Build the problem of an OPLib file (``--oplib``): start = goal = its depot.

    The budget is its ``COST_LIMIT``, the rewards its scores (the depot's 0 in the
    problem, counted by ``route_score``), edges TSPLIB's integer distances unless
    ``--no-integer-distances``; the cost model deterministic unless ``--kappa``.
    """
    from nco2_ros.instances.oplib import read_oplib

    instance = read_oplib(args.oplib)
    integer = True if args.integer_distances is None else args.integer_distances
    return instance, instance.to_problem(args.pf, edge_cost(args, 1.0), integer=integer)


def top_team(args: argparse.Namespace) -> tuple[TopInstance, Team]:
    """
    Build the fleet of a Team Orienteering file of Chao's format (``--top``).

    ``m`` robots (``--robots`` must be 1, its default, or ``m``), each from the first
    point to the last within ``tmax``; continuous Euclidean lengths unless
    ``--integer-distances``; the cost model deterministic unless ``--kappa``.
    """
    from nco2_ros.instances.oplib import read_top
    from nco2_ros.solver.team import Team

    instance = read_top(args.top)
    if args.robots not in (1, instance.robots):
        raise ValueError(f'--robots {args.robots}: {args.top} is for {instance.robots} robots '
                         '(its m)')
    problems = instance.to_problems(args.pf, edge_cost(args, 1.0),
                                    integer=bool(args.integer_distances))
    return instance, Team(problems)


def read_sites(path: Path) -> np.ndarray:
    """
    Return a sites file's rows, ``x y`` or ``x y reward`` on each line: shape (n, 2 or 3).

    Errors name the file and the line (and the row, the 0-based index --start and
    --goal use): a word that is no number, rows of different lengths, coordinates
    that are not finite, rewards that are not finite and >= 0.
    """
    import numpy as np

    from nco2_ros.instances.tsplib import check_reward_sum, number_lines

    rows = number_lines(path, 'sites are "x y" or "x y reward" per line')
    if not rows:
        raise ValueError(f'{path}: no sites; expected at least 2 rows of "x y" or "x y reward"')
    first_line, first = rows[0]
    for line_number, numbers in rows:
        if len(numbers) not in (2, 3):
            raise ValueError(f'{path}: line {line_number} has {len(numbers)} numbers; a site is '
                             '"x y" or "x y reward"')
        if len(numbers) != len(first):
            raise ValueError(f'{path}: line {line_number} has {len(numbers)} numbers but line '
                             f'{first_line} has {len(first)}: every row must have as many')
    for row, (line_number, numbers) in enumerate(rows):
        if not all(math.isfinite(value) for value in numbers[:2]):
            raise ValueError(f'{path}: row {row} (line {line_number}): coordinates must be '
                             f'finite, got {numbers[0]:g} {numbers[1]:g}')
        if len(numbers) == 3 and not (math.isfinite(numbers[2]) and numbers[2] >= 0.0):
            raise ValueError(f'{path}: row {row} (line {line_number}): the reward must be '
                             f'finite and >= 0, got {numbers[2]:g}')
    if len(rows) < 2:
        raise ValueError(f'{path}: expected at least 2 rows of "x y" or "x y reward"')
    table = np.array([numbers for _, numbers in rows], dtype=np.float64)
    if table.shape[1] == 3:
        check_reward_sum(path, table[:, 2])
    return table


def map_problem(args: argparse.Namespace) -> tuple[MapInstance, float]:
    """Build the instance the map options describe, and the seconds the map took."""
    import numpy as np

    from nco2_ros.instances.tsplib import benchmark_rewards, read_rewards
    from nco2_ros.maps.grid import DrivableGrid, GridSettings
    from nco2_ros.maps.instance import map_instance
    from nco2_ros.maps.occupancy import OccupancyMap

    if args.sites is None:
        raise ValueError('--map needs --sites')
    if args.budget is None and args.budget_samples is None:
        raise ValueError('--map needs --budget or --budget-samples')
    if args.max_map_cells < 1:
        raise ValueError(f'--max-map-cells must be >= 1, got {args.max_map_cells}')
    table = read_sites(args.sites)
    n = len(table)
    if args.rewards_file is not None:
        rewards = read_rewards(args.rewards_file, n)
    elif table.shape[1] == 3:
        rewards = table[:, 2]
    else:
        rewards = benchmark_rewards(n, args.rewards_seed)
    goal = n - 1 if args.goal is None else args.goal
    for flag, index in (('--start', args.start), ('--goal', goal)):
        if not 0 <= index < n:
            raise ValueError(f'{flag} {index} is not a row of {args.sites} (0..{n - 1})')
    rewards = np.array(rewards, dtype=np.float64)
    rewards[[args.start, goal]] = 0.0  # the paper's convention: ends carry no reward
    budget = read_budget(args)
    tick = time.perf_counter()
    grid = DrivableGrid(OccupancyMap.load(args.map), GridSettings(
        occupied_threshold=args.occupied_threshold, unknown_is_free=args.unknown_is_free,
        robot_radius=args.robot_radius, snap_tolerance=args.snap_tolerance,
        max_cells=args.max_map_cells, outside_is_occupied=not args.outside_is_free))
    instance = map_instance(grid, table[:, :2], rewards, args.start, goal, budget, args.pf,
                            edge_cost(args))
    return instance, time.perf_counter() - tick


def vertex_list(text: str | None, flag: str, default: list[int], n: int) -> list[int]:
    """Return the comma-separated vertices of ``flag`` (``default`` when not given)."""
    if text is None:
        return default
    try:
        values = [int(v) for v in text.split(',')]
    except ValueError:
        raise ValueError(f'{flag} must be comma-separated vertex numbers, got {text!r}') from None
    if len(values) != len(default):
        raise ValueError(f'{flag} needs one vertex per robot ({len(default)}), got {len(values)}')
    for v in values:
        if not 0 <= v < n:
            raise ValueError(f'{flag}: vertex {v} is not in 0..{n - 1}')
    return values


def team_problem(args: argparse.Namespace) -> Team:
    """Build the fleet the TSPLIB and team options describe (depots carry no reward)."""
    import numpy as np

    from nco2_ros.instances.tsplib import benchmark_rewards, read_rewards, read_tsplib
    from nco2_ros.solver.team import Team

    if args.robots < 1:
        raise ValueError(f'--robots must be >= 1, got {args.robots}')
    if getattr(args, 'map', None) is not None:
        raise ValueError('--robots > 1 needs --tsplib (maps plan one robot)')
    tsp = read_tsplib(args.tsplib)
    n = tsp.num_vertices
    k = args.robots
    starts = vertex_list(args.starts, '--starts', list(range(k)), n)
    goals = vertex_list(args.goals, '--goals', starts, n)
    if args.budgets is None:
        budgets = [read_budget(args, tsp)] * k
    else:
        try:
            budgets = [float(v) for v in args.budgets.split(',')]
        except ValueError:
            raise ValueError(f'--budgets must be comma-separated numbers, '
                             f'got {args.budgets!r}') from None
        if len(budgets) != k:
            raise ValueError(f'--budgets needs one budget per robot ({k}), got {len(budgets)}')
    rewards = np.array(read_rewards(args.rewards_file, n) if args.rewards_file is not None
                       else benchmark_rewards(n, args.rewards_seed), dtype=np.float64)
    rewards[starts + goals] = 0.0  # a depot is no one's site
    cost_model = edge_cost(args)
    integer = bool(getattr(args, 'integer_distances', False))
    return Team(tuple(tsp.to_problem(rewards, budget, args.pf, start=start, goal=goal,
                                     cost_model=cost_model, integer=integer)
                      for start, goal, budget in zip(starts, goals, budgets)))
