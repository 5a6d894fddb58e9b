"""
``nco2-solve``: plan one SOPCC instance from a TSPLIB file, or from sites on a map.

Or a deterministic orienteering benchmark: an OPLib ``.oplib`` file (``--oplib``,
one route from the depot back to it) or a Team Orienteering file of Chao's format
(``--top``, a fleet); their costs are the plain lengths (``kappa`` 1) unless
``--kappa`` says otherwise.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import sys
from typing import Sequence, TYPE_CHECKING

from nco2_ros.cli.args import (add_fleet_arguments, flag_names, is_fleet, map_problem,
                               MAX_MAP_CELLS, OneLineParser, oplib_problem, SOLVE_METHODS,
                               stopping_rule, TEAM_METHODS, team_problem, top_team,
                               tsplib_problem)
from nco2_ros.core.choices import TORCH_FREE_METHODS

if TYPE_CHECKING:  # torch and the solver are imported after the arguments are read
    from nco2_ros.solver.solve import SolveParams
    from nco2_ros.solver.team import Team

PROG = 'nco2-solve'


def _parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog=PROG,
        description='Solve a Stochastic Orienteering Problem with Chance Constraints on a '
                    'TSPLIB graph, or on sites of an occupancy map with drivable distances, '
                    'and print the path, its reward and failure probability.',
    )
    graph = parser.add_mutually_exclusive_group(required=True)
    graph.add_argument('--tsplib', type=Path, help='TSPLIB .tsp file')
    graph.add_argument('--map', type=Path,
                       help='map_server map (YAML + PGM); needs --sites; distances are the '
                            'drivable geodesics')
    graph.add_argument('--oplib', type=Path,
                       help='OPLib .oplib file (TYPE : OP): one route from its depot back to '
                            'it within its COST_LIMIT; the JSON\'s oplib_score counts the '
                            'depot\'s score, as OPLib does')
    graph.add_argument('--top', type=Path,
                       help='Team Orienteering file of Chao\'s format (n, m, tmax, then "x y '
                            'score" rows): m robots from the first point to the last, each '
                            'within tmax')
    parser.add_argument('--sites', type=Path,
                        help='--map: one point per line, "x y" or "x y reward" in meters in '
                             'the map frame (start and goal are rows, see --start/--goal)')
    parser.add_argument('--robot-radius', type=float, default=0.3,
                        help='--map: obstacles are inflated by this many meters')
    parser.add_argument('--occupied-threshold', type=int, default=65,
                        help='--map: cells with occupancy >= this (0..100) are obstacles')
    parser.add_argument('--unknown-is-free', action='store_true',
                        help='--map: drive through unknown cells')
    parser.add_argument('--snap-tolerance', type=float, default=0.5,
                        help='--map: meters a point inside an obstacle may move to free space')
    parser.add_argument('--outside-is-free', action='store_true',
                        help='--map: let the robot\'s disc reach past the map\'s edge (by '
                             'default the outside is an obstacle, as in Nav2)')
    parser.add_argument('--max-map-cells', type=int, default=MAX_MAP_CELLS,
                        help='--map: refuse maps of more cells (default %(default)s): time and '
                             'memory grow with them')
    budget = parser.add_mutually_exclusive_group()
    budget.add_argument('--budget', type=float,
                        help='travel budget (default: half the optimal tour of a .opt.tour '
                             'file beside the .tsp, the paper\'s convention)')
    budget.add_argument('--budget-samples', type=Path,
                        help='file of budget samples (one number per line): uncertain energy')
    parser.add_argument('--pf', type=float, default=0.1, help='failure bound P_f in (0, 1)')
    parser.add_argument('--start', type=int, default=0,
                        help='start vertex (0-based; --map: row of --sites)')
    parser.add_argument('--goal', type=int, help='goal vertex (0-based; default: last)')
    rewards = parser.add_mutually_exclusive_group()
    rewards.add_argument('--rewards-seed', type=int, default=0,
                         help='rewards = numpy.random.default_rng(SEED).random(N)')
    rewards.add_argument('--rewards-file', type=Path, help='one reward per vertex')
    parser.add_argument('--kappa', type=float,
                        help='deterministic share of the edge cost, in [0, 1]; 1: no '
                             'randomness, a path fails exactly when longer than the budget '
                             '(default: 0.5 as in the paper; 1 with --oplib and --top)')
    parser.add_argument('--integer-distances', action=argparse.BooleanOptionalAction,
                        help='measure edges with TSPLIB\'s integer distances of the '
                             'EDGE_WEIGHT_TYPE (nint for EUC_2D, as OPLib\'s cost limits; '
                             '--top: nint of the Euclidean length) (default: on with --oplib, '
                             'off otherwise: continuous lengths)')
    parser.add_argument('--method', choices=SOLVE_METHODS, default='guided',
                        help='nco2: learned heatmap (+ active search); baseline: the paper\'s '
                             'hand-made heuristic; local: insertion + 2-opt + drop/add local '
                             'search; milp: SAA-MILP with HiGHS (set --time-limit); guided: '
                             'one heatmap walk, then iterated local search from its best path, '
                             'hedged by a chain from the direct path (--iterations descents; '
                             'the default, as in the planner node)')
    parser.add_argument('--as-iters', type=int, default=0,
                        help='nco2: active-search iterations (paper: 50 below 200 nodes, '
                             '100 above)')
    parser.add_argument('--as-lr', type=float, default=0.1, help='nco2: active-search step size')
    parser.add_argument('--model', type=Path, help='nco2: weights file (default: shipped model)')
    parser.add_argument('--rollouts', type=int, default=100, help='paths per iteration (K)')
    parser.add_argument('--samples', type=int, default=100, help='SAA cost samples per edge (S)')
    parser.add_argument('--sample-heuristic', action='store_true',
                        help='sample from softmax of the heuristic instead of greedy arg-max')
    parser.add_argument('--iterations', type=int, default=1,
                        help='baseline: walks of --rollouts paths, fresh samples each; '
                             'nco2 without --as-iters: walks from the predicted heatmap; '
                             'local: descents (later ones restart from perturbed paths)')
    parser.add_argument('--time-limit', type=float,
                        help='stop after this many seconds (milp default: 60)')
    parser.add_argument('--milp-samples', type=int, default=100,
                        help='milp: cost samples Q of the SAA (more: fewer P_f violations)')
    parser.add_argument('--milp-alpha', type=float,
                        help='milp: share of samples allowed over budget (default: --pf)')
    parser.add_argument('--milp-cold', action='store_true',
                        help='milp: no warm start from the local-search path')
    parser.add_argument('--cold', action='store_true',
                        help='no warm-up solve first: time_s then includes the process\'s '
                             'one-time costs (compiled kernels, first model pass, ~0.35 s)')
    parser.add_argument('--threads', type=int, default=1,
                        help='torch intra-op threads (default 1, as the planner node: with two '
                             'threads beside a busy process the heatmap took 0.84 s instead of '
                             '0.02 s); more can help on an idle computer')
    parser.add_argument('--seed', type=int, default=0, help='random seed (same seed, same path)')
    parser.add_argument('--plot', type=Path, help='write a PNG of the path here')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    team = add_fleet_arguments(parser)
    team.add_argument('--team-method', choices=TEAM_METHODS, default='joint',
                      help='joint: assign and route together; sequential: one robot after '
                           'another on what the ones before left')
    return parser


# Options only one kind of run reads: given to another, they are refused, never ignored.
MAP_ONLY = ('sites', 'robot_radius', 'occupied_threshold', 'unknown_is_free', 'snap_tolerance',
            'outside_is_free', 'max_map_cells')
# What an OPLib or TOP file fixes itself (budget, rewards, ends; TOP: the fleet too).
BENCHMARK_FIXED = ('budget', 'budget_samples', 'start', 'goal', 'rewards_seed', 'rewards_file')
ONE_ROBOT_ONLY = {'start': '--starts', 'goal': '--goals', 'iterations': '--time-limit'}


def _check_options(args: argparse.Namespace, parser: argparse.ArgumentParser) -> None:
    """Raise ValueError for an option the run would not read (its value is not the default)."""
    def given(name: str) -> bool:
        return getattr(args, name) != parser.get_default(name)

    def flag(name: str) -> str:
        return '--' + name.replace('_', '-')

    if args.map is None:
        for name in MAP_ONLY:
            if given(name):
                raise ValueError(f'{flag(name)} needs --map')
    elif args.integer_distances is not None:
        raise ValueError('--integer-distances needs --tsplib, --oplib or --top (a map\'s '
                         'distances are drivable geodesics)')
    benchmark = '--oplib' if args.oplib is not None else '--top' if args.top is not None else ''
    if benchmark:
        for name in BENCHMARK_FIXED:
            if given(name):
                raise ValueError(f'{flag(name)}: {benchmark} takes the budget, the scores '
                                 'and the depots from its file')
        if args.oplib is not None and is_fleet(args):
            raise ValueError('--oplib plans one route; a fleet is --top or --tsplib')
        if args.top is not None:
            for name in ('starts', 'goals', 'budgets'):
                if given(name):
                    raise ValueError(f'{flag(name)}: --top takes the depots and tmax from '
                                     'its file')
            if given('iterations'):
                raise ValueError('--iterations plans one robot; a fleet takes --time-limit')
    if args.top is None and is_fleet(args):
        for name, instead in ONE_ROBOT_ONLY.items():
            if given(name):
                raise ValueError(f'{flag(name)} plans one robot; a fleet takes {instead}')
    elif args.top is None and given('team_method'):
        raise ValueError('--team-method needs a fleet (--robots > 1)')
    if args.threads < 1:
        raise ValueError(f'--threads must be >= 1, got {args.threads}')
    if args.milp_samples < 1:  # before SolveParams, whose message says num_samples
        raise ValueError(f'--milp-samples must be an integer >= 1, got {args.milp_samples}')


def warm_up(params: SolveParams) -> None:
    """Pay the process's one-time costs (``nco2_ros.solver.solve.warm_up``) before timing."""
    from nco2_ros.solver.solve import warm_up as warm_up_solver

    warm_up_solver(params)


def _params(args: argparse.Namespace) -> SolveParams:
    """Return the search the options describe (every robot's, in a fleet)."""
    from nco2_ros.solver.solve import SolveParams

    return SolveParams(
        method=args.method, num_rollouts=args.rollouts, num_samples=args.samples,
        greedy=not args.sample_heuristic, active_search_iterations=args.as_iters,
        active_search_lr=args.as_lr, milp_samples=args.milp_samples,
        milp_alpha=args.milp_alpha, milp_warm_start=not args.milp_cold,
        model_path=str(args.model) if args.model is not None else None,
    )


def _team_main(args: argparse.Namespace, params: SolveParams, team: Team | None = None,
               extra: dict | None = None) -> int:
    """Plan a fleet (``--robots`` > 1, or ``--top``); print each robot's path and the totals."""
    import numpy as np

    from nco2_ros.core.stop import MaxRuntime
    from nco2_ros.solver.team import DEFAULT_SECONDS, solve_team, TeamParams, warm_up_team

    team = team_problem(args) if team is None else team
    limit = args.time_limit if args.time_limit is not None else DEFAULT_SECONDS * team.size
    if not args.cold:
        warm_up(params)
        warm_up_team()
    result = solve_team(team, TeamParams(args.team_method, params), MaxRuntime(limit),
                        seed=args.seed)
    robots = [{'name': name, 'start': robot.start, 'goal': robot.goal,
               'budget': float(np.mean(robot.budget)), 'path': list(path), 'reward': reward,
               'length': float(robot.path_distances(path).sum()),
               'failure': failure, 'meets_pf': meets}
              for name, robot, path, reward, failure, meets in zip(
                  team.names, team.robots, result.paths, result.rewards, result.failures,
                  result.meets_pf)]
    summary = {'instance': team.robots[0].name, 'num_vertices': team.robots[0].num_vertices,
               'p_f': args.pf, 'method': result.method, 'robot_method': params.method,
               'seed': args.seed, 'robots': robots, 'total_reward': result.total_reward,
               'all_meet_pf': all(result.meets_pf), 'time_s': result.runtime,
               'search_rounds': result.moves, 'improving_rounds': result.accepted,
               **(extra or {})}
    if args.plot is not None:
        from nco2_ros.cli.plotting import plot_team  # matplotlib only when asked for

        title = (f'{summary["instance"]}: {team.size} robots, {result.method}  '
                 f'R = {result.total_reward:.2f} (P_f = {100 * args.pf:.0f}% each)')
        summary['plot'] = str(plot_team(team, result.paths, args.plot, title))
    if args.json:
        print(json.dumps(summary))
        return 0
    print(f'{summary["instance"]}: {summary["num_vertices"]} vertices, {team.size} robots, '
          f'P_f {args.pf}, {result.method}')
    for robot in robots:
        print(f'{robot["name"]} (budget {robot["budget"]:g}): reward {robot["reward"]:.3f}  '
              f'failure {robot["failure"]:.4f}  path {" ".join(map(str, robot["path"]))}')
    print(f'total reward {result.total_reward:.3f}  every robot within P_f: '
          f'{"yes" if all(result.meets_pf) else "NO"}  time {result.runtime:.3f} s')
    if 'plot' in summary:
        print(f'plot: {summary["plot"]}')
    return 0


def torch_threads(threads: int) -> None:
    """Give torch ``threads`` intra-op threads (importing it: only methods that use it call)."""
    import torch
    torch.set_num_threads(threads)


def main(argv: Sequence[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    instance = None
    try:
        _check_options(args, parser)
        # Heavy imports (torch, numba, scipy, the solver) after the arguments are read.
        import numpy as np

        from nco2_ros.solver.solve import solve

        if args.top is not None:
            top, team = top_team(args)
            torch_threads(args.threads)
            return _team_main(args, _params(args), team,
                              {'format': 'top', 'tmax': top.tmax, 'top_robots': top.robots})
        if is_fleet(args):
            torch_threads(args.threads)
            return _team_main(args, _params(args))
        oplib = None
        if args.oplib is not None:
            oplib, problem = oplib_problem(args)
            name = problem.name
            if args.plot is not None and problem.coordinates is None:
                raise ValueError(f'--plot: {args.oplib} has an EXPLICIT distance matrix and no '
                                 'coordinates to draw')
        elif args.map is not None:
            instance, t_map = map_problem(args)
            problem = instance.problem
            name = problem.name or f'{args.sites.name} on {args.map.name}'
        else:
            problem = tsplib_problem(args)
            name = problem.name
        params = _params(args)
        stop = stopping_rule(args)
        if args.method not in TORCH_FREE_METHODS:
            torch_threads(args.threads)
        if not args.cold:
            warm_up(params)
        result = solve(problem, params, stop, seed=args.seed)
    except (OSError, ValueError) as error:
        print(f'{PROG}: error: {flag_names(error)}', file=sys.stderr)
        return 2
    # A map's problem leaves unreachable rows out: its paths are told as rows of --sites.
    path = ([instance.vertices[v] for v in result.path] if instance is not None
            else list(result.path))
    summary = {
        'instance': name,
        'num_vertices': problem.num_vertices,
        'budget': problem.budget.tolist() if problem.budget.size > 1 else float(problem.budget[0]),
        'p_f': problem.p_f,
        'start': problem.start,
        'goal': problem.goal,
        'method': result.method,
        'seed': args.seed,
        'threads': args.threads,
        'path': path,
        'reward': result.reward,
        'failure': result.failure,
        'failure_method': result.failure_method,
        'failure_stderr': result.failure_stderr,
        'meets_pf': result.meets_pf,
        'least_risk': result.stats.least_risk,
        'time_s': result.runtime,
        't_model': result.stats.t_model,
        't_as': result.stats.t_as,
        't_path': result.stats.t_path,
        'iterations': result.stats.iterations,
        'rollouts': result.stats.rollouts,
        'unique_paths': result.stats.unique_paths,
        'evaluated_paths': result.stats.evaluated_paths,
    }
    if oplib is not None:
        summary.update(format='oplib', cost_limit=oplib.cost_limit,
                       oplib_score=oplib.route_score(result.path),
                       route_cost=float(problem.path_distances(result.path).sum()),
                       integer_distances=args.integer_distances is not False)
    if instance is not None:
        route = instance.route(result.path)
        grid = instance.geodesics.grid
        summary.update(start=instance.vertices[problem.start],
                       goal=instance.vertices[problem.goal],
                       moved=[{'row': m.index, 'from': list(m.source), 'to': list(m.position),
                               'distance': m.distance} for m in instance.moved],
                       unreachable=[{'row': v, 'reason': instance.reasons[v]}
                                    for v in instance.unreachable],
                       route_length_m=float(problem.path_distances(result.path).sum()),
                       route=np.round(route, 4).tolist(), t_map=t_map, rows=len(instance.points),
                       lattice={'step': grid.block, 'nodes': grid.num_nodes,
                                'cells': int(grid.free.size)})
    milp = result.stats.milp
    if milp is not None:
        summary.update(milp_status=milp.status, milp_bound=milp.bound, milp_gap=milp.gap,
                       milp_t_first=milp.t_first, milp_t_best=milp.t_best,
                       milp_violated_samples=milp.violated_samples)
    if args.plot is not None:
        from nco2_ros.cli.plotting import plot_path, plot_route  # matplotlib only when asked for

        title = (f'{name}: {result.method}  R = {result.reward:.2f}  '
                 f'F = {100 * result.failure:.1f}% (P_f = {100 * problem.p_f:.0f}%)')
        if instance is None:
            summary['plot'] = str(plot_path(problem, result.path, args.plot, title))
        else:
            summary['plot'] = str(plot_route(instance, result.path, args.plot, title))
    if args.json:
        print(json.dumps(summary))
    else:
        print(f'{name}: {problem.num_vertices} vertices, budget {summary["budget"]}, '
              f'P_f {problem.p_f}')
        print(f'path ({len(path)} vertices): {" ".join(map(str, path))}')
        print(f'reward {result.reward:.3f}  failure {result.failure:.4f} ({result.failure_method})'
              f'  meets P_f: {"yes" if result.meets_pf else "NO"}  time {result.runtime:.3f} s')
        if oplib is not None:
            print(f'OPLib score {summary["oplib_score"]:g} (the depot\'s included)  route cost '
                  f'{summary["route_cost"]:g} of COST_LIMIT {oplib.cost_limit:g}')
        if instance is not None:
            for m in instance.moved:
                print(f'row {m.index} moved {m.distance:.2f} m out of an obstacle: '
                      f'({m.source[0]:g}, {m.source[1]:g}) -> '
                      f'({m.position[0]:g}, {m.position[1]:g})')
            for v in instance.unreachable:
                print(f'row {v} unreachable: {instance.reasons[v]}')
        if milp is not None:
            first = 'none' if milp.t_first is None else f'{milp.t_first:.2f} s'
            print(f'milp: {milp.status}, bound {milp.bound:.3f}, gap {100 * milp.gap:.1f}%, '
                  f'first feasible {first}, SAA samples over budget {milp.violated_samples}')
        if 'plot' in summary:
            print(f'plot: {summary["plot"]}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
