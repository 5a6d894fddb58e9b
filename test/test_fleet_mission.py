import json

import numpy as np
import pytest
from test_cli import write_tsp
from test_team import field

from nco2_ros.mission.fleet import FleetSettings, run_fleet_mission, simulate_fleet
from nco2_ros.mission.settings import (DEFAULT_POLICY, EstimatorSettings, GaugeSettings,
                                       LearningSettings, MissionSettings, WorldSettings)
from nco2_ros.mission.simulate import simulate
from nco2_ros.cli.mission import main as mission_main
from nco2_ros.solver.solve import SolveParams
from nco2_ros.core.stop import MaxIterations

FAST = FleetSettings(MissionSettings(params=SolveParams(method='local'), stop=MaxIterations(1),
                                     learning=LearningSettings(learn_energy_model=False)),
                     first_plan_seconds=0.2)


@pytest.mark.parametrize('policy', ['independent', 'joint'])
def test_robots_drive_at_once_and_never_visit_a_site_twice(policy):
    team = field(robots=3, sites=24, seed=5, budget=1.0)
    summary = simulate_fleet(team, policy, 6, seed=1, settings=FAST)
    assert summary.sites_visited_twice == 0 and len(summary.failure_rates) == 3
    for outcome in summary.outcomes:
        for robot, visited, reward, failed in zip(team.robots, outcome.visited,
                                                  outcome.rewards, outcome.failed):
            assert visited[0] == robot.start
            assert reward == pytest.approx(float(robot.rewards[list(visited[1:])].sum()))
            assert failed or visited[-1] == robot.goal or len(visited) == 1
        stops = [v for visited in outcome.visited for v in visited[1:-1]]
        assert len(stops) == len(set(stops)) and not set(stops) & team.depots
    assert summary.reward_mean > 0.0


def test_the_same_seed_gives_the_same_independent_mission():
    team = field(robots=2, sites=16, seed=6, budget=1.0)
    first = run_fleet_mission(team, 'independent', 3, 2, FAST)
    assert first == run_fleet_mission(team, 'independent', 3, 2, FAST)
    with pytest.raises(ValueError, match='policy must be one of'):
        simulate_fleet(team, 'greedy', 1)


def test_nco2_mission_runs_a_fleet(capsys, tmp_path):
    tsp = write_tsp(tmp_path / 'field.tsp', np.random.default_rng(3).random((14, 2)) * 100.0)
    code = mission_main(['--tsplib', str(tsp), '--robots', '2', '--budgets', '150,200',
                         '--missions', '3', '--method', 'local', '--json'])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and set(out['policies']) == {'independent', 'joint'}
    assert out['true_energy_scale'] == 1.0 and out['learn_energy_model']  # the world it drove
    assert all(p['sites_visited_twice'] == 0 and len(p['failure_rates']) == 2
               for p in out['policies'].values())
    code = mission_main(['--tsplib', str(tsp), '--robots', '2', '--budget', '100',
                         '--fleet-policy', 'auction'])
    assert code == 2 and '--fleet-policy must name' in capsys.readouterr().err


@pytest.mark.parametrize('world', [
    {'world': WorldSettings(energy_scale=1.3),
     'learning': LearningSettings(learn_energy_model=True)},
    {'world': WorldSettings(kappa=0.2),
     'gauge': GaugeSettings(every=0.25, quantum=0.01, noise=0.02)},
    {'estimator': EstimatorSettings(noise=0.05, persistence=0.5)},
])
def test_a_fleet_robot_drives_as_one_robot_does_under_a_wrong_model_and_a_noisy_gauge(world):
    """A fleet of one is the one-robot mission, learning, gauge and estimator included."""
    team = field(robots=1, sites=16, seed=3, budget=3.0)
    settings = MissionSettings(params=SolveParams(method='local'), stop=MaxIterations(1),
                               **world)
    alone = simulate(team.robots[0], DEFAULT_POLICY, 4, seed=5, settings=settings)
    fleet = simulate_fleet(team, 'independent', 4, seed=5, settings=FleetSettings(settings))
    assert [(o.failed, o.visited) for o in alone.outcomes] == [
        (o.failed[0], o.visited[0]) for o in fleet.outcomes]
    assert [o.reward for o in alone.outcomes] == pytest.approx(
        [o.rewards[0] for o in fleet.outcomes])


def test_nco2_mission_drives_a_fleet_in_a_world_other_than_its_model(capsys, tmp_path):
    tsp = write_tsp(tmp_path / 'field.tsp', np.random.default_rng(3).random((14, 2)) * 100.0)
    code = mission_main(['--tsplib', str(tsp), '--robots', '2', '--budgets', '150,200',
                         '--missions', '2', '--method', 'local', '--fleet-policy', 'joint',
                         '--true-energy-scale', '1.2', '--gauge-every', '20',
                         '--gauge-noise', '0.01'])
    out = capsys.readouterr().out
    assert code == 0 and 'true energy x 1.2' in out and 'a gauge every 20' in out
    assert '| joint | 2 |' in out
    code = mission_main(['--tsplib', str(tsp), '--robots', '2', '--budgets', '150,200',
                         '--gauge-noise', '2'])
    assert code == 2 and '--gauge-noise must be' in capsys.readouterr().err
