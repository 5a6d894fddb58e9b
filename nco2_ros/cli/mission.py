"""``nco2-mission``: simulate closed-loop missions of planning policies on a TSPLIB graph."""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path
import sys
from typing import Sequence

from nco2_ros.cli.args import (add_fleet_arguments, flag_names, OneLineParser, team_problem,
                               tsplib_problem)
from nco2_ros.mission.parallel import add_arguments, check
from nco2_ros.core.stop import MaxIterations

PROG = 'nco2-mission'
COLUMNS = ('policy', 'missions', 'failures', 'failure_rate', 'failure_wilson_lo',
           'failure_wilson_hi', 'reward_mean', 'reward_zero_on_fail_mean', 'decisions_mean',
           'decision_time_mean', 'decision_time_p95', 'risk_cut_mean', 'risk_left_mean')


def _parser() -> OneLineParser:
    parser = OneLineParser(prog=PROG, description=(
        'Run N missions per policy: the robot follows its plan, edge costs are realized '
        '(the same ones for every policy), it replans as the policy says; print failure '
        'rates (95% Wilson interval), rewards and decision times.'))
    parser.add_argument('--tsplib', required=True, type=Path, help='TSPLIB .tsp file')
    budget = parser.add_mutually_exclusive_group()
    budget.add_argument('--budget', type=float, help='travel budget (default: half the '
                        'optimal tour of a .opt.tour file beside the .tsp)')
    budget.add_argument('--budget-samples', type=Path,
                        help='budget samples, one per line: each mission draws its true '
                             'budget from them')
    parser.add_argument('--pf', type=float, default=0.1, help='failure bound P_f in (0, 1)')
    parser.add_argument('--start', type=int, default=0, help='start vertex (0-based)')
    parser.add_argument('--goal', type=int, help='goal vertex (0-based; default: last)')
    rewards = parser.add_mutually_exclusive_group()
    rewards.add_argument('--rewards-seed', type=int, default=0,
                         help='rewards = numpy.random.default_rng(SEED).random(N)')
    rewards.add_argument('--rewards-file', type=Path, help='one reward per vertex')
    parser.add_argument('--kappa', type=float, default=0.5, help='deterministic cost share')
    parser.add_argument('--method', choices=('guided', 'nco2', 'baseline', 'local'),
                        default='guided', help="planner at every decision (guided: the node's)")
    parser.add_argument('--iterations', type=int, default=1,
                        help='iterations per decision (guided, local: descents; nco2, '
                             'baseline: walks), so that a seed gives the same missions')
    parser.add_argument('--policy', default='plan-once,replan,closed-loop',
                        help='comma-separated: plan-once, replan, replan:K (every K-th '
                             'vertex), risk-budget (the mission\'s allowance over replans, '
                             'plans measured as if followed to the end), look-ahead '
                             '(risk-budget paying the next stop what the cap would drop), '
                             'closed-loop (risk-budget with plans measured under replanning: '
                             'the node\'s default)')
    parser.add_argument('--missions', type=int, default=200, help='missions per policy')
    parser.add_argument('--seed', type=int, default=0, help='mission seed (same seed, same '
                        'worlds)')
    parser.add_argument('--estimate-noise', type=float, default=0.0,
                        help='relative sd of the battery estimate the planner sees (0: the '
                             'exact residual)')
    parser.add_argument('--estimate-persistence', type=float, default=0.0,
                        help='correlation of the estimate\'s error between decisions, [0, 1] '
                             '(0: new every time, 1: one error per mission)')
    parser.add_argument('--fuse-estimates', action='store_true',
                        help='plan on the estimates fused with the distance driven (the '
                             'node\'s fuse_energy), not the newest alone')
    parser.add_argument('--risk-margin', type=float, default=0.1,
                        help='risk-budget, look-ahead, closed-loop: share of P_f held back '
                             'from the mission (the first allowance is (1 - this) P_f), [0, 1); '
                             'the node\'s default')
    parser.add_argument('--true-energy-scale', type=float, default=1.0,
                        help='the world: the robot really spends this many times what the '
                             'planner\'s cost model says (a wrong energy_per_meter)')
    parser.add_argument('--true-kappa', type=float,
                        help='the world: the true deterministic cost share (default: --kappa)')
    parser.add_argument('--true-from-prior', action='store_true',
                        help='the world: each mission a different robot, its rate and kappa '
                             'drawn from the learner\'s prior (--energy-rate-cv, '
                             '--energy-kappa-sd), times --true-energy-scale')
    parser.add_argument('--true-site-energy', type=float, default=0.0,
                        help='the world: what each visit to a site spends besides travel '
                             '(sampling, waiting; the budget\'s unit)')
    parser.add_argument('--site-energy', type=float, default=0.0,
                        help='what the planner expects a visit to spend (the node\'s '
                             'site_energy_wh; learning starts there)')
    parser.add_argument('--learn-energy', action=argparse.BooleanOptionalAction, default=True,
                        help='learn the energy rate and kappa from the legs driven and plan '
                             'with the posterior predictive (nco2_ros.energy), as the node '
                             'does by default')
    parser.add_argument('--calibration-file', type=Path, metavar='FILE',
                        help='start every mission\'s learner from this model (the node\'s '
                             'calibration_file), written by --save-calibration')
    parser.add_argument('--save-calibration', type=Path, metavar='FILE',
                        help='drive one mission (mission 0 of --seed, the first --policy), '
                             'write what the robot learned to FILE and stop')
    parser.add_argument('--energy-rate-cv', type=float,
                        help='coefficient of variation of the rate prior (default: the '
                             'node\'s energy_rate_cv)')
    parser.add_argument('--energy-kappa-sd', type=float,
                        help='sd of the kappa prior around --kappa, 0: known (default: the '
                             'node\'s energy_kappa_sd)')
    parser.add_argument('--max-plan-risk', type=float, default=0.0,
                        help='risk-budget, look-ahead, closed-loop: no plan may fail with a '
                             'higher probability than this or P_f (closed-loop: under '
                             'replanning; the node\'s max_plan_risk; 0: P_f, 1: no cap)')
    parser.add_argument('--rollouts', type=int, default=100, help='paths per walk (K)')
    parser.add_argument('--samples', type=int, default=100, help='SAA samples per edge (S)')
    parser.add_argument('--gauge-every', type=float, default=0.0,
                        help='a battery gauge read every this many distance units while the '
                             'robot drives (0: none); the planner sees its newest reading')
    parser.add_argument('--gauge-quantum', type=float, default=0.0,
                        help='--gauge-every: readings rounded to this share of the starting '
                             'energy (e.g. 0.01)')
    parser.add_argument('--gauge-noise', type=float, default=0.0,
                        help='--gauge-every: relative sd of a reading\'s error')
    parser.add_argument('--gauge-correlation', type=float, default=0.9,
                        help='--gauge-every: correlation of the error from reading to reading')
    parser.add_argument('--gauge-uncertainty', type=float, default=0.05,
                        help='--gauge-every: relative sd the planner spreads a reading by (the '
                             'node\'s energy_uncertainty)')
    add_fleet_arguments(parser).add_argument(
        '--fleet-policy', default='independent,joint',
        help='--robots > 1: comma-separated fleet policies (nco2_ros.mission.fleet: '
             'independent, joint); every robot replans closed-loop (the node\'s default) '
             'on arrival, with the configured energy model')
    add_arguments(parser)  # missions stop after one iteration per decision, not on a clock
    parser.add_argument('--csv', type=Path, help='write one row per policy here')
    parser.add_argument('--markdown', type=Path, help='write a Markdown table here')
    parser.add_argument('--plot', type=Path, help='PNG: reward distribution, failure vs P_f')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    # Heavy imports (torch, numba, scipy, the solver) after the argument checks.
    from tqdm import tqdm

    from nco2_ros.mission.settings import DEFAULT_POLICY, parse_policy
    from nco2_ros.mission.simulate import simulate

    if args.robots != 1 or args.starts or args.goals or args.budgets:
        return _fleet_main(args)
    try:
        policies = [name.strip() for name in args.policy.split(',') if name.strip()]
        if not policies:
            raise ValueError('--policy names no policy')
        for name in policies:
            parse_policy(name)
        if args.missions < 1:
            raise ValueError(f'--missions must be >= 1, got {args.missions}')
        if args.workers < 1:
            raise ValueError(f'--workers must be >= 1, got {args.workers}')
        check(args.workers, args.ray)
        problem = tsplib_problem(args)
        settings = mission_settings(args)
        if args.save_calibration is not None:
            return _save_calibration(args, problem, policies[0], settings)
    except (ImportError, OSError, ValueError) as error:
        print(f'{PROG}: error: {flag_names(error)}', file=sys.stderr)
        return 2
    summaries = []
    with tqdm(total=len(policies) * args.missions, desc='missions', unit='mission',
              file=sys.stderr, disable=None) as bar:
        for name in policies:
            bar.set_postfix_str(name)
            summaries.append(simulate(problem, name, args.missions, args.seed, settings,
                                      progress=bar.update, workers=args.workers,
                                      ray_address=args.ray))
    rows = [summary.as_dict() for summary in summaries]
    if args.csv is not None:
        args.csv.parent.mkdir(parents=True, exist_ok=True)
        with open(args.csv, 'w', newline='') as handle:
            writer = csv.DictWriter(handle, COLUMNS)
            writer.writeheader()
            writer.writerows(rows)
    if args.markdown is not None:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(markdown(problem, args, rows))
    if args.plot is not None:
        from nco2_ros.cli.plotting import plot_missions  # matplotlib only when asked for

        plot_missions(summaries, problem.p_f, args.plot,
                      f'{problem.name}: {args.method}, {args.missions} missions per policy')
    if args.json:
        print(json.dumps({
            'instance': problem.name, 'p_f': problem.p_f, 'method': args.method,
            'iterations': args.iterations,
            'budget': float(problem.budget[0]) if problem.budget.size == 1
            else problem.budget.tolist(), 'seed': args.seed, **world_fields(args, settings),
            'default_policy': DEFAULT_POLICY,
            'policies': {row['policy']: row for row in rows}}))
    else:
        print(markdown(problem, args, rows), end='')
    return 0


def _save_calibration(args, problem, policy: str, settings) -> int:
    """``--save-calibration``: one mission, then what its robot learned, in a file."""
    from nco2_ros.mission.simulate import calibration_mission

    model = calibration_mission(problem, policy, args.seed, settings)
    model.save(args.save_calibration)
    low, high = model.rate_interval()
    print(f'{args.save_calibration}: {model.observations} legs of mission 0 (seed {args.seed}, '
          f'{policy}): rate {model.rate_mean:.4g} x the configured (90 % {low:.4g}-{high:.4g}), '
          f'kappa {model.kappa_mean:.3g}')
    return 0


def mission_settings(args):
    """Return the ``MissionSettings`` the options describe (one robot's, or each fleet robot's)."""
    from nco2_ros.mission.settings import (EstimatorSettings, GaugeSettings, LearningSettings,
                                           MissionSettings, RiskSettings, WorldSettings)
    from nco2_ros.solver.solve import SolveParams

    if args.iterations < 1:
        raise ValueError(f'--iterations must be >= 1, got {args.iterations}')
    return MissionSettings(
        params=SolveParams(method=args.method, num_rollouts=args.rollouts,
                           num_samples=args.samples),
        stop=MaxIterations(args.iterations),
        risk=RiskSettings(max_plan_risk=args.max_plan_risk, risk_margin=args.risk_margin),
        estimator=EstimatorSettings(noise=args.estimate_noise,
                                    persistence=args.estimate_persistence,
                                    fuse_energy=args.fuse_estimates),
        world=WorldSettings(energy_scale=args.true_energy_scale, kappa=args.true_kappa,
                            from_prior=args.true_from_prior,
                            site_energy=args.true_site_energy),
        learning=LearningSettings(
            learn_energy_model=args.learn_energy, site_energy=args.site_energy,
            calibration_file=str(args.calibration_file or ''),
            **{name: value for name, value in (('energy_rate_cv', args.energy_rate_cv),
                                               ('energy_kappa_sd', args.energy_kappa_sd))
               if value is not None}),
        gauge=GaugeSettings(every=args.gauge_every, quantum=args.gauge_quantum,
                            noise=args.gauge_noise, correlation=args.gauge_correlation,
                            energy_uncertainty=args.gauge_uncertainty))


def world_fields(args, settings) -> dict[str, object]:
    """Return what a mission's JSON says of the world, the estimator and the learner."""
    world, learning = settings.world, settings.learning
    return {
        'estimate_noise': args.estimate_noise,
        'estimate_persistence': args.estimate_persistence,
        'fuse_energy': args.fuse_estimates, 'true_energy_scale': args.true_energy_scale,
        'true_kappa': args.kappa if args.true_kappa is None else args.true_kappa,
        'true_from_prior': world.from_prior,
        'true_site_energy': world.site_energy, 'site_energy': learning.site_energy,
        'learn_energy_model': learning.learn_energy_model,
        'calibration_file': learning.calibration_file,
        'energy_rate_cv': learning.energy_rate_cv,
        'energy_kappa_sd': learning.energy_kappa_sd, 'max_plan_risk': args.max_plan_risk,
        'gauge_every': args.gauge_every, 'gauge_quantum': args.gauge_quantum,
        'gauge_noise': args.gauge_noise}


def _fleet_main(args) -> int:
    """``--robots`` > 1: fleet missions per fleet policy; a table of each robot's failure."""
    from nco2_ros.mission.fleet import FLEET_POLICIES, FleetSettings, simulate_fleet

    try:
        policies = [name.strip() for name in args.fleet_policy.split(',') if name.strip()]
        for name in policies:
            if name not in FLEET_POLICIES:
                raise ValueError(f'--fleet-policy must name {", ".join(FLEET_POLICIES)}, '
                                 f'got {name!r}')
        if args.missions < 1:
            raise ValueError(f'--missions must be >= 1, got {args.missions}')
        check(args.workers, args.ray)
        team = team_problem(args)
        settings = FleetSettings(mission_settings(args))
    except (ImportError, OSError, ValueError) as error:
        print(f'{PROG}: error: {flag_names(error)}', file=sys.stderr)
        return 2
    summaries = [simulate_fleet(team, name, args.missions, args.seed, settings, args.workers,
                                args.ray) for name in policies]
    if args.json:
        print(json.dumps({'instance': team.robots[0].name, 'robots': list(team.names),
                          'p_f': args.pf, 'seed': args.seed,
                          **world_fields(args, settings.robot), 'policies': {
                              s.policy: {'missions': s.missions, 'reward_mean': s.reward_mean,
                                         'failure_rates': list(s.failure_rates),
                                         'failure_wilson_hi': list(s.failure_wilson_hi),
                                         'sites_visited_twice': s.sites_visited_twice}
                              for s in summaries}}))
        return 0
    print(f'{team.robots[0].name}, {team.size} robots, P_f {args.pf:g}, method {args.method}, '
          f'seed {args.seed}, estimate noise {args.estimate_noise:g}{truth(args)}\n')
    print('| fleet policy | missions | fleet reward | failure per robot (95% Wilson upper) | '
          'sites visited twice |')
    print('|---|---|---|---|---|')
    for s in summaries:
        failures = ', '.join(f'{rate:.3f} ({high:.3f})'
                             for rate, high in zip(s.failure_rates, s.failure_wilson_hi))
        print(f'| {s.policy} | {s.missions} | {s.reward_mean:.2f} | {failures} | '
              f'{s.sites_visited_twice} |')
    return 0


def truth(args) -> str:
    """Return what the world spends and what the robots learn, for a table's title."""
    gauge = (f', a gauge every {args.gauge_every:g} (quantum {args.gauge_quantum:g}, noise '
             f'{args.gauge_noise:g})' if args.gauge_every > 0.0 else '')
    return (f', true energy x {args.true_energy_scale:g}'
            + (' (each mission a robot from the prior)' if args.true_from_prior else '')
            + f', true kappa {args.kappa if args.true_kappa is None else args.true_kappa:g}'
            + (', learning the energy model' if args.learn_energy else '') + gauge)


def markdown(problem, args, rows) -> str:
    lines = [f'{problem.name}, P_f {problem.p_f:g}, method {args.method}, seed {args.seed}, '
             f'estimate noise {args.estimate_noise:g}{truth(args)}', '',
             '| policy | missions | failure (95% Wilson) | reward | reward, failed = 0 | '
             'decisions | ms / decision |', '|---|---|---|---|---|---|---|']
    for row in rows:
        lines.append(
            f'| {row["policy"]} | {row["missions"]} | {row["failure_rate"]:.3f} '
            f'[{row["failure_wilson_lo"]:.3f}, {row["failure_wilson_hi"]:.3f}] | '
            f'{row["reward_mean"]:.2f} | {row["reward_zero_on_fail_mean"]:.2f} | '
            f'{row["decisions_mean"]:.1f} | {row["decision_time_mean"] * 1e3:.1f} |')
    return '\n'.join(lines) + '\n'


if __name__ == '__main__':
    sys.exit(main())
