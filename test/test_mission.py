"""Closed-loop missions: common random numbers, risk accounting, the CLI."""

import dataclasses
import json
import math

import numpy as np
import pytest

from nco2_ros import Problem, SolveParams
from nco2_ros.energy import EnergyModel, EnergyPrior
from nco2_ros.mission.decide import decide, residual_problem
from nco2_ros.mission.settings import (EstimatorSettings, GaugeSettings, LearningSettings,
                                       MissionSettings, parse_policy, RiskSettings,
                                       WorldSettings)
from nco2_ros.mission.simulate import simulate
from nco2_ros.mission.world import Estimate, World
from nco2_ros.cli.mission import main
from nco2_ros.mission.ledger import RiskLedger
from nco2_ros.core.stop import MaxIterations

# The policies under a model that is right: no learning, no cap (the defaults guard against a
# wrong model, test_energy.py).
LOCAL = MissionSettings(params=SolveParams(method='local'),
                        risk=RiskSettings(max_plan_risk=1.0),
                        learning=LearningSettings(learn_energy_model=False))


def with_margin(settings, margin):
    """Return ``settings`` with the risk rule's margin ``margin``."""
    return dataclasses.replace(settings, risk=dataclasses.replace(settings.risk,
                                                                  risk_margin=margin))


def small_problem(seed=0, n=12, budget=2.2, p_f=0.1):
    rng = np.random.default_rng(seed)
    points = rng.random((n, 2))
    return Problem.from_coordinates(points, rng.random(n), 0, n - 1, budget, p_f)


def test_policies_see_the_same_worlds_and_runs_repeat():
    problem = small_problem()
    once = simulate(problem, 'plan-once', 30, seed=4, settings=LOCAL)
    again = simulate(problem, 'plan-once', 30, seed=4, settings=LOCAL)
    budget = simulate(problem, 'risk-budget', 30, seed=4, settings=LOCAL)
    assert once.outcomes == again.outcomes
    # Same first decision (the same first plan) and the same true budget, mission by mission.
    for a, b in zip(once.outcomes, budget.outcomes):
        assert a.budget == b.budget and a.first_failure == b.first_failure
    for outcome in once.outcomes:
        assert outcome.decisions == 1 and outcome.visited[0] == problem.start
        assert outcome.reward == pytest.approx(problem.path_reward(outcome.visited))
        assert outcome.failed == (outcome.spent > outcome.budget)
        assert outcome.failed or outcome.visited[-1] == problem.goal


def test_risk_budget_keeps_the_mission_within_pf_and_collects_at_least_plan_once():
    problem = small_problem(seed=1, n=14, budget=2.0, p_f=0.1)
    once = simulate(problem, 'plan-once', 300, seed=0, settings=LOCAL)
    # Without a margin the allowance starts at P_f, as plan-once's plan does.
    budget = simulate(problem, 'risk-budget', 300, seed=0,
                      settings=with_margin(LOCAL, 0.0))
    replan = simulate(problem, 'replan', 300, seed=0, settings=LOCAL)
    assert once.failure_wilson_lo <= 0.1 and budget.failure_wilson_lo <= 0.1
    assert budget.reward_mean >= 0.99 * once.reward_mean
    assert budget.decisions_mean > 1 and replan.decisions_mean > 1
    assert 0.0 <= budget.failure_wilson_lo <= budget.failure_rate <= budget.failure_wilson_hi


def test_replan_every_k_vertices_and_noisy_estimates():
    problem = small_problem(seed=2)
    every_two = simulate(problem, 'replan:2', 20, seed=1, settings=LOCAL)
    every_one = simulate(problem, 'replan', 20, seed=1, settings=LOCAL)
    assert every_two.decisions_mean < every_one.decisions_mean
    noisy = MissionSettings(params=SolveParams(method='local'),
                            estimator=EstimatorSettings(noise=0.05))
    summary = simulate(problem, 'risk-budget', 20, seed=1, settings=noisy)
    assert summary.missions == 20 and np.isfinite(summary.reward_mean)


def test_estimate_errors_persist_as_asked_and_fused_readings_narrow_the_belief():
    problem = small_problem(seed=2)

    def readings(**fields):
        settings = MissionSettings(estimator=EstimatorSettings(noise=0.05, **fields))
        world = World(problem, 3, 0, settings)
        estimate = Estimate(problem, world, settings)
        first = estimate.residual(0.0, 0, problem.cost_model)
        estimate.legs.append(0.3)
        return world, first, estimate.residual(0.3, 1, problem.cost_model)

    world, first, second = readings(persistence=1.0)
    # One error for the mission: both readings over- or underestimate by the same factor.
    # (Up to the mean of each reading's own spread, about 1 %.)
    assert first.mean() / world.budget == pytest.approx(second.mean() / (world.budget - 0.3),
                                                        rel=1e-2)
    _, new_first, new_second = readings()
    np.testing.assert_array_equal(new_first, first)
    assert new_second.mean() / (world.budget - 0.3) != pytest.approx(
        first.mean() / world.budget, rel=3e-2)
    _, fused_first, fused_second = readings(fuse_energy=True)
    np.testing.assert_array_equal(fused_first, first)  # nothing to fuse the first with
    assert fused_second.std() < 0.9 * new_second.std()
    assert fused_second.mean() != pytest.approx(new_second.mean())
    with pytest.raises(ValueError, match='estimator.persistence must be in'):
        EstimatorSettings(persistence=1.5)


def test_budget_samples_are_conditioned_on_survival():
    problem = Problem.from_coordinates(small_problem().coordinates, small_problem().rewards,
                                       0, 11, np.linspace(1.8, 2.6, 9), 0.1)
    summary = simulate(problem, 'risk-budget', 20, seed=0, settings=LOCAL)
    assert {o.budget for o in summary.outcomes} <= set(problem.budget.tolist())


@pytest.mark.parametrize('name', ['replan:0', 'replan:x', 'sometimes'])
def test_unknown_policies_are_refused(name):
    with pytest.raises(ValueError, match='policy'):
        parse_policy(name)


def test_cli_json_and_files(capsys, tsplib_dir, tmp_path):
    code = main(['--tsplib', str(tsplib_dir / 'berlin52.tsp'), '--budget', '3771', '--method',
                 'baseline', '--rollouts', '20', '--missions', '4', '--policy',
                 'plan-once,risk-budget', '--json',
                 '--csv', str(tmp_path / 'm.csv'), '--markdown', str(tmp_path / 'm.md'),
                 '--plot', str(tmp_path / 'm.png')])
    assert code == 0
    result = json.loads(capsys.readouterr().out)
    assert result['default_policy'] == 'closed-loop'
    assert set(result['policies']) == {'plan-once', 'risk-budget'}
    for row in result['policies'].values():
        assert row['missions'] == 4
        for key in ('failure_rate', 'failure_wilson_hi', 'reward_mean',
                    'reward_zero_on_fail_mean', 'decision_time_mean', 'decision_time_p95'):
            assert key in row
    assert (tmp_path / 'm.csv').read_text().startswith('policy,missions')
    assert '| risk-budget | 4 |' in (tmp_path / 'm.md').read_text()
    assert (tmp_path / 'm.png').stat().st_size > 10_000


def test_missions_in_parallel_are_the_serial_ones():
    problem = small_problem(seed=3, n=12, budget=2.0, p_f=0.1)
    settings = MissionSettings(params=SolveParams(method='baseline', num_rollouts=20),
                               stop=MaxIterations(1), world=WorldSettings(energy_scale=1.1),
                               learning=LearningSettings(learn_energy_model=True))
    serial = simulate(problem, 'risk-budget', 6, seed=5, settings=settings)
    parallel = simulate(problem, 'risk-budget', 6, seed=5, settings=settings, workers=2)
    assert parallel.outcomes == serial.outcomes


def test_cli_missions_in_parallel_are_the_serial_ones(capsys, tsplib_dir, tmp_path):
    common = ['--tsplib', str(tsplib_dir / 'berlin52.tsp'), '--budget', '3771', '--method',
              'baseline', '--rollouts', '20', '--missions', '6', '--policy',
              'plan-once,risk-budget', '--json']
    runs = []
    for workers in ('1', '2'):
        table = tmp_path / f'{workers}.md'
        assert main([*common, '--workers', workers, '--markdown', str(table)]) == 0
        rows = json.loads(capsys.readouterr().out)['policies']
        for row in rows.values():
            del row['decision_time_mean'], row['decision_time_p95']  # clocks, not outcomes
        # ms / decision, the table's last column, likewise
        runs.append((rows, [line.rsplit('|', 2)[0] for line in table.read_text().splitlines()]))
    assert runs[1] == runs[0]
    assert main([*common, '--workers', '0']) == 2
    assert '--workers must be >= 1' in capsys.readouterr().err


def test_a_perfect_gauge_is_the_exact_residual_and_a_real_one_repeats():
    problem = small_problem(seed=2, n=12, budget=2.0, p_f=0.1)
    params = SolveParams(method='baseline', num_rollouts=20)
    exact = MissionSettings(params=params, stop=MaxIterations(1),
                            world=WorldSettings(energy_scale=1.2),
                            learning=LearningSettings(learn_energy_model=True))
    perfect = dataclasses.replace(exact, gauge=GaugeSettings(every=0.05, energy_uncertainty=0.0))
    assert (simulate(problem, 'plan-once', 6, seed=4, settings=perfect).outcomes
            == simulate(problem, 'plan-once', 6, seed=4, settings=exact).outcomes)
    # As the node, a policy that replans decides on every reading, also on the way.
    on_readings = simulate(problem, 'risk-budget', 6, seed=4, settings=perfect).outcomes
    at_stops = simulate(problem, 'risk-budget', 6, seed=4, settings=exact).outcomes
    assert all(o.decisions > 2 * s.decisions for o, s in zip(on_readings, at_stops))
    real = dataclasses.replace(perfect, gauge=GaugeSettings(every=0.05, quantum=0.01,
                                                            noise=0.02, energy_uncertainty=0.05))
    first = simulate(problem, 'risk-budget', 6, seed=4, settings=real)
    assert first.outcomes == simulate(problem, 'risk-budget', 6, seed=4, settings=real).outcomes
    with pytest.raises(ValueError, match='gauge.quantum'):
        GaugeSettings(quantum=1.5)


def test_cli_worlds_that_spend_more_than_configured(capsys, tsplib_dir):
    common = ['--tsplib', str(tsplib_dir / 'berlin52.tsp'), '--budget', '3771', '--method',
              'baseline', '--missions', '12', '--policy', 'plan-once', '--json', '--rollouts',
              '20']
    assert main(common) == 0
    plain = json.loads(capsys.readouterr().out)
    assert main([*common, '--true-energy-scale', '1.3', '--true-kappa', '0.2',
                 '--true-site-energy', '10']) == 0
    costly = json.loads(capsys.readouterr().out)
    assert (costly['true_energy_scale'], costly['true_kappa']) == (1.3, 0.2)
    assert (costly['true_site_energy'], costly['site_energy']) == (10.0, 0.0)
    assert (plain['true_energy_scale'], plain['true_kappa']) == (1.0, 0.5)
    assert (costly['policies']['plan-once']['failures']
            > plain['policies']['plan-once']['failures'])
    assert main([*common, '--learn-energy', '--policy', 'risk-budget', '--missions', '3',
                 '--gauge-every', '20', '--gauge-quantum', '0.01', '--gauge-noise', '0.01']) == 0
    gauged = json.loads(capsys.readouterr().out)
    assert gauged['learn_energy_model'] is True and gauged['gauge_quantum'] == 0.01


@pytest.mark.parametrize('extra, message', [
    (['--policy', 'often'], 'policy must be one of'),
    (['--missions', '0'], '--missions must be >= 1'),
    (['--estimate-noise', '2'], '--estimate-noise must be in'),
    (['--risk-margin', '1'], '--risk-margin must be in'),
    (['--estimate-persistence', '2'], '--estimate-persistence must be in'),
    (['--true-energy-scale', '0'], '--true-energy-scale must be > 0'),
    (['--true-kappa', '1.5'], 'kappa must be in [0, 1)'),
    (['--learn-energy', '--energy-rate-cv', '0'], 'rate_cv out of range'),
    (['--true-kappa', '0.2', '--true-from-prior'], '--true-kappa and --true-from-prior exclude'),
    (['--site-energy', '-1'], '--site-energy must be >= 0'),
    (['--max-plan-risk', '2'], '--max-plan-risk must be in'),
    (['--gauge-quantum', '1.5'], '--gauge-quantum must be >= 0'),
    (['--gauge-uncertainty', '1'], '--gauge-uncertainty must be >= 0'),
    (['--samples', '0'], '--samples must be an integer >= 1'),
    (['--rollouts', '0'], '--rollouts must be an integer >= 1'),
    (['--pf', '1.5'], '--pf must be in (0, 1)'),
])
def test_cli_errors_are_one_line(capsys, tsplib_dir, extra, message):
    code = main(['--tsplib', str(tsplib_dir / 'berlin52.tsp'), '--budget', '3771', *extra])
    err = capsys.readouterr().err
    assert code == 2 and message in err and err.count('\n') == 1


def test_a_risk_margin_holds_back_part_of_pf():
    problem = small_problem(seed=1, n=14, budget=2.0, p_f=0.1)
    full, held = (simulate(problem, 'risk-budget', 100, seed=0,
                           settings=with_margin(LOCAL, margin))
                  for margin in (0.0, 0.5))
    assert max(o.first_failure for o in held.outcomes) <= 0.05 + 1e-12
    assert max(o.first_failure for o in full.outcomes) > 0.05
    assert held.failures <= full.failures
    with pytest.raises(ValueError, match='risk.risk_margin must be in'):
        RiskSettings(risk_margin=1.0)


def test_benchmark_quick_mode_runs():
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / 'benchmarks' / 'missions.py'
    done = subprocess.run([sys.executable, str(script), '--quick'], capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert '| random20_pf0.1 | 0.1 | **risk-budget (nco2, margin 0.1)** |' in done.stdout
    parallel = subprocess.run([sys.executable, str(script), '--quick', '--workers', '2'],
                              capture_output=True, text=True, timeout=300)
    assert parallel.returncode == 0, parallel.stderr

    def without_timing(table):  # ms / decision is the one column a run's own
        return [line.split('|')[:-3] + line.split('|')[-2:] for line in table.splitlines()]

    assert without_timing(parallel.stdout) == without_timing(done.stdout)


def test_a_world_whose_visits_cost_energy_is_learned_and_planned_around():
    problem = small_problem(seed=1, n=14, budget=2.0, p_f=0.1)
    params = SolveParams(method='baseline', num_rollouts=30)
    blind = MissionSettings(params=params, stop=MaxIterations(1),
                            world=WorldSettings(site_energy=0.15),
                            learning=LearningSettings(learn_energy_model=False))
    told = dataclasses.replace(blind, learning=LearningSettings(learn_energy_model=False,
                                                                site_energy=0.15))
    once_blind = simulate(problem, 'plan-once', 60, seed=3, settings=blind)
    once_told = simulate(problem, 'plan-once', 60, seed=3, settings=told)
    for outcome in once_blind.outcomes:  # each site visited cost 0.15 besides travel
        sites = [v for v in outcome.visited[1:] if v != problem.goal]
        assert outcome.spent >= 0.15 * len(sites)
    # A plan that takes visits for free fails far more often than P_f; one that knows what
    # they cost stays within it, and so does a mission that learns it from the stays.
    assert once_blind.failure_rate > 4 * problem.p_f
    assert once_told.failure_wilson_lo <= problem.p_f
    learning = dataclasses.replace(blind, learning=LearningSettings(learn_energy_model=True))
    assert simulate(problem, 'risk-budget', 60, seed=3,
                    settings=learning).failure_wilson_lo <= problem.p_f
    with pytest.raises(ValueError, match='world.site_energy'):
        WorldSettings(site_energy=-1.0)


def test_a_decision_on_the_way_to_a_stop_plans_through_it_once_and_pays_its_visit():
    problem = small_problem(seed=4)
    here, stop, visit = problem.start, 5, 0.1
    budget = np.array([1.0, 1.5])
    vertices, residual = residual_problem(problem, here, [here], budget, problem.cost_model,
                                          (stop, 0.2), visit)
    # The stop is where the robot's vertex leads, not a site it could collect again later.
    assert stop not in vertices and vertices[0] == here
    assert residual.distances[0, 1] == pytest.approx(0.2 + problem.distances[stop,
                                                                             vertices[1]])
    assert np.allclose(residual.budget, budget - visit)
    settings = MissionSettings(params=SolveParams(method='local'), stop=MaxIterations(1))
    for plan in ([here, stop, problem.goal], [here, stop, 3, 7, problem.goal]):
        path, failure = decide(problem, settings, here=here, visited=[here], plan=plan,
                               budget=budget, ledger=None, seed=0,
                               cost_model=problem.cost_model, visit=visit, approach=(stop, 0.2))
        assert path[:2] == [here, stop] and path.count(stop) == 1 and 0.0 <= failure <= 1.0
    # risk-budget: the followed rest is measured from the robot on its way, stop and all.
    ledger = RiskLedger()
    plan, _ = decide(problem, settings, here=here, visited=[here], plan=[], budget=budget,
                     ledger=ledger, seed=0, cost_model=problem.cost_model, visit=visit)
    path, _ = decide(problem, settings, here=here, visited=[here], plan=plan, budget=budget,
                     ledger=ledger, seed=1, cost_model=problem.cost_model, visit=visit,
                     approach=(plan[1], 0.1))
    assert path[1] == plan[1] and path.count(plan[1]) == 1


def test_the_simulator_plans_with_the_nodes_method_and_a_seed_repeats(capsys, tmp_path):
    rng = np.random.default_rng(3)
    points = rng.random((14, 2)) * 100.0
    tsp = tmp_path / 'field14.tsp'
    tsp.write_text('NAME : field14\nTYPE : TSP\nDIMENSION : 14\nEDGE_WEIGHT_TYPE : EUC_2D\n'
                   'NODE_COORD_SECTION\n'
                   + ''.join(f'{i + 1} {x:.3f} {y:.3f}\n' for i, (x, y) in enumerate(points))
                   + 'EOF\n')
    common = ['--tsplib', str(tsp), '--budget', '150', '--missions', '3', '--policy',
              'risk-budget', '--json']
    runs = []
    for _ in range(2):
        assert main(common) == 0  # guided, the node's method, by default
        runs.append(json.loads(capsys.readouterr().out))
    assert runs[0]['method'] == 'guided' and runs[0]['iterations'] == 1
    for run in runs:
        for row in run['policies'].values():
            del row['decision_time_mean'], row['decision_time_p95']  # clocks, not outcomes
    assert runs[1] == runs[0]
    assert main([*common, '--iterations', '0']) == 2
    assert '--iterations must be >= 1' in capsys.readouterr().err


def test_the_missions_plot_labels_its_axes_and_explains_the_mean_markers(tmp_path,
                                                                         monkeypatch):
    from types import SimpleNamespace

    import matplotlib
    from matplotlib.figure import Figure

    from nco2_ros.cli.plotting import plot_missions

    saved = []
    monkeypatch.setattr(Figure, 'savefig', lambda figure, *args, **kwargs: saved.append(figure))
    summaries = [SimpleNamespace(policy=name, outcomes=[SimpleNamespace(reward=r)
                                                        for r in rewards],
                                 failure_rate=rate, failure_wilson_lo=rate / 2,
                                 failure_wilson_hi=rate * 2)
                 for name, rewards, rate in (('plan-once', [1.0, 2.0, 4.0], 0.2),
                                             ('risk-budget', [2.0, 3.0, 3.5], 0.05))]
    plot_missions(summaries, 0.1, tmp_path / 'm.png', 'two policies')
    (figure,) = saved
    rewards, failures = figure.axes
    assert rewards.get_xlabel() == 'policy' and rewards.get_ylabel()
    assert failures.get_xlabel() == 'policy' and failures.get_ylabel()
    texts = [text.get_text() for text in rewards.get_legend().get_texts()]
    assert 'mean' in texts and 'median' in texts
    mean_marker = rewards.get_legend().legend_handles[texts.index('mean')]
    means = [line for line in rewards.lines
             if line.get_marker() == matplotlib.rcParams['boxplot.meanprops.marker']]
    assert len(means) == 2 and mean_marker.get_marker() == means[0].get_marker()
    assert mean_marker.get_markerfacecolor() == means[0].get_markerfacecolor()
    assert any('P_f' in text.get_text() for text in failures.get_legend().get_texts())


def test_a_calibration_from_one_mission_starts_the_next_missions_learner(
        capsys, tsplib_dir, tmp_path):
    common = ['--tsplib', str(tsplib_dir / 'berlin52.tsp'), '--budget', '3771', '--method',
              'baseline', '--rollouts', '20', '--true-energy-scale', '1.15']
    robot = tmp_path / 'robot.json'
    assert main([*common, '--policy', 'risk-budget', '--seed', '7',
                 '--save-calibration', str(robot)]) == 0
    assert str(robot) in capsys.readouterr().out
    learned = EnergyModel.load(robot)
    assert learned.observations > 5 and learned.rate_mean > 1.05  # it drove a costlier robot
    settings = dataclasses.replace(LOCAL, learning=LearningSettings(calibration_file=str(robot)))
    start = settings.energy_model(small_problem())
    assert start.observations == learned.observations and start.rate_mean == learned.rate_mean
    assert main([*common, '--policy', 'risk-budget', '--missions', '2', '--json',
                 '--calibration-file', str(robot)]) == 0
    assert json.loads(capsys.readouterr().out)['calibration_file'] == str(robot)
    # A node's file is in Wh per meter: refused, not misread as relative rates.
    node_file = tmp_path / 'node.json'
    EnergyModel(EnergyPrior(energy_per_meter=0.05)).save(node_file)
    for path, message in ((node_file, 'units of 0.05 per meter'),
                          (tmp_path / 'missing.json', 'cannot read')):
        assert main([*common, '--missions', '1', '--calibration-file', str(path)]) == 2
        err = capsys.readouterr().err
        assert '--calibration-file: ' in err and message in err and err.count('\n') == 1
    assert main([*common, '--no-learn-energy', '--save-calibration', str(robot)]) == 2
    assert 'learns nothing' in capsys.readouterr().err


def test_the_ledger_accounts_for_the_risk_it_does_not_spend():
    # Under the planner's own model the mission's failure, what the cap cut and what was left
    # at the goal (negative: a way home that overdrew it) add up to the first allowance.
    problem = small_problem(seed=2, n=14, budget=2.0)
    capped = dataclasses.replace(LOCAL, risk=RiskSettings(max_plan_risk=0.0, risk_margin=0.1))
    summary = simulate(problem, 'risk-budget', 200, seed=3, settings=capped)
    reached = [o for o in summary.outcomes if not o.failed]
    assert all(o.risk_cut >= 0.0 for o in summary.outcomes)
    assert all(o.risk_left is not None for o in reached)
    assert all(o.risk_left is None for o in summary.outcomes if o.failed)
    assert summary.risk_cut_mean > 0.01  # the cap binds after costly legs
    spent = summary.failure_rate + summary.risk_cut_mean + (
        summary.risk_left_mean * len(reached) / summary.missions)
    assert spent == pytest.approx(0.9 * problem.p_f, abs=0.04)  # 200 missions' error
    once = simulate(problem, 'plan-once', 5, seed=3, settings=LOCAL)
    assert once.risk_cut_mean == 0.0 and math.isnan(once.risk_left_mean)
