import numpy as np
import pytest

from nco2_ros.instances.tsplib import benchmark_rewards, read_rewards, read_tour, read_tsplib

PAPER_TABLE = {  # instance: (nodes, optimal tour length, paper budget)
    'berlin52': (52, 7542, 3771), 'st70': (70, 675, 337), 'eil101': (101, 629, 314),
    'ch150': (150, 6528, 3264), 'tsp225': (225, 3916, 1958), 'a280': (280, 2579, 1289),
}


@pytest.mark.parametrize('name', sorted(PAPER_TABLE))
def test_paper_instances_and_their_optimal_tours(tsplib_dir, name):
    nodes, tour_length, budget = PAPER_TABLE[name]
    instance = read_tsplib(tsplib_dir / f'{name}.tsp')
    assert instance.num_vertices == nodes and instance.edge_weight_type == 'EUC_2D'
    tour = read_tour(tsplib_dir / f'{name}.opt.tour')
    assert sorted(tour) == list(range(nodes))
    assert instance.tour_length(tour) == tour_length
    assert tour_length // 2 == budget


def test_coordinates_stay_floats_and_distances_are_continuous(tmp_path):
    path = tmp_path / 'tiny.tsp'
    path.write_text('NAME : tiny\nTYPE : TSP\nDIMENSION : 3\nEDGE_WEIGHT_TYPE : EUC_2D\n'
                    'NODE_COORD_SECTION\n1 0.5 0\n2 1.5 0\n3 0.5 1.25\nEOF\n')
    instance = read_tsplib(path)
    assert instance.name == 'tiny'
    np.testing.assert_array_equal(instance.coordinates[2], [0.5, 1.25])
    d = instance.distances()
    assert d[0, 1] == 1.0 and d[0, 2] == 1.25
    problem = instance.to_problem(np.ones(3), budget=5.0, p_f=0.1)
    assert (problem.start, problem.goal) == (0, 2)


@pytest.mark.parametrize('kind, expected, rounded', [
    ('CEIL_2D', 5.0, 5 + 5 + 10),
    ('ATT', 5.0 / np.sqrt(10.0), 2 + 2 + 4),
])
def test_ceil_and_att_metrics(tmp_path, kind, expected, rounded):
    path = tmp_path / 'x.tsp'
    path.write_text(f'NAME: x\nEDGE_WEIGHT_TYPE: {kind}\nDIMENSION: 3\nNODE_COORD_SECTION\n'
                    '1 0 0\n2 3 4\n3 6 8\n')
    instance = read_tsplib(path)
    assert instance.distances()[0, 1] == pytest.approx(expected)
    assert instance.tour_length([0, 1, 2]) == rounded


def test_geo_metric_matches_tsplib(tmp_path):
    # TSPLIB GEO: DDD.MM coordinates; Berlin (52.31 N, 13.24 E) to Munich (48.08 N, 11.34 E).
    path = tmp_path / 'geo.tsp'
    path.write_text('NAME: geo\nEDGE_WEIGHT_TYPE: GEO\nDIMENSION: 2\nNODE_COORD_SECTION\n'
                    '1 52.31 13.24\n2 48.08 11.34\nEOF\n')
    distance = read_tsplib(path).distances()[0, 1]
    assert 490 < distance < 510  # km


def test_unsupported_or_broken_files_are_rejected(tmp_path):
    explicit = tmp_path / 'e.tsp'
    explicit.write_text('NAME: e\nEDGE_WEIGHT_TYPE: EXPLICIT\nDIMENSION: 2\n')
    with pytest.raises(ValueError, match='EXPLICIT is not supported'):
        read_tsplib(explicit)
    short = tmp_path / 's.tsp'
    short.write_text('NAME: s\nEDGE_WEIGHT_TYPE: EUC_2D\nDIMENSION: 3\nNODE_COORD_SECTION\n'
                     '1 0 0\n2 1 1\nEOF\n')
    with pytest.raises(ValueError, match='DIMENSION'):
        read_tsplib(short)


def test_benchmark_rewards_convention(tmp_path):
    np.testing.assert_array_equal(benchmark_rewards(5, 0), np.random.default_rng(0).random(5))
    rewards = tmp_path / 'r.txt'
    rewards.write_text('# rewards\n1.0\n2.5\n0\n')
    np.testing.assert_array_equal(read_rewards(rewards, 3), [1.0, 2.5, 0.0])
    with pytest.raises(ValueError, match='expected 4'):
        read_rewards(rewards, 4)
