import csv
import json
import subprocess
import sys

import pytest
import torch

from nco2_ros import MaxIterations, MaxRuntime, Problem
from nco2_ros.instances.datasets import EVALUATION_DATASETS, load_dataset
from nco2_ros.instances.generate import random_problem
from nco2_ros.heatmap.network import HeatmapModel, load_model, ModelConfig, PAPER_WEIGHTS
from nco2_ros.heatmap.active_search import active_search, BestFeasible
from nco2_ros.cli.train import main as train_main, plot_main
from nco2_ros.heatmap.training import train, TrainConfig
from nco2_ros.heatmap.walk import ProblemBatch

TINY = dict(num_vertices=10, steps_per_epoch=2, batch_size=3, num_rollouts=6, num_samples=20,
            eval_rollouts=2)


def test_evaluation_datasets_are_the_papers():
    expected = [(50, 50, 1.5, 0.1), (50, 50, 2.0, 0.05), (25, 100, 1.5, 0.1),
                (25, 100, 2.0, 0.05)]
    for spec, (count, n, budget, p_f) in zip(EVALUATION_DATASETS, expected):
        problems = load_dataset(spec)
        assert len(problems) == count
        assert all(p.num_vertices == n and p.budget[0] == budget and p.p_f == p_f
                   for p in problems)


def test_training_resumes_exactly_where_it_stopped(tmp_path):
    straight = train(TrainConfig(epochs=3, **TINY), seed=1, out_dir=tmp_path / 'a',
                     progress=False)
    train(TrainConfig(epochs=2, **TINY), seed=1, out_dir=tmp_path / 'b', progress=False)
    resumed = train(TrainConfig(epochs=3, **TINY), seed=1, out_dir=tmp_path / 'b', resume=True,
                    progress=False)
    a, b = load_model(straight), load_model(resumed)
    for p, q in zip(a.parameters(), b.parameters()):
        assert torch.equal(p, q)
    rows = list(csv.DictReader((tmp_path / 'b' / 'log.csv').open()))
    assert [r['epoch'] for r in rows] == ['1', '2', '3']
    assert float(rows[-1]['n100_b2_pf0.05']) > 0
    with pytest.raises(ValueError, match='another config or seed'):
        train(TrainConfig(epochs=4, **TINY), seed=2, out_dir=tmp_path / 'b', resume=True,
              progress=False)


def test_train_cli_and_training_plot(tmp_path, capsys):
    config = tmp_path / 'tiny.yaml'
    config.write_text('\n'.join(f'{k}: {v}' for k, v in TINY.items()) + '\nepochs: 1\n')
    out = str(tmp_path / 'pop')
    assert train_main(['--config', str(config), '--seed', '0', '--out', out]) == 0
    assert train_main(['--config', str(config), '--seed', '0', '--objective', 'reinforce_b',
                       '--out', str(tmp_path / 'b')]) == 0
    png = tmp_path / 'curves.png'
    assert plot_main([str(tmp_path / 'pop'), str(tmp_path / 'b'), '-o', str(png)]) == 0
    assert png.read_bytes()[:4] == b'\x89PNG'
    bad = tmp_path / 'bad.yaml'
    bad.write_text('learning_rate: 3\n')
    assert train_main(['--config', str(bad), '--seed', '0', '--out', str(tmp_path / 'x')]) == 2
    assert 'unknown options learning_rate' in capsys.readouterr().err
    assert json.loads((tmp_path / 'pop' / 'run.json').read_text())['device'] == 'cpu'
    with pytest.raises(SystemExit):
        train_main(['--config', str(config), '--out', str(tmp_path / 'x')])  # seed is required


def test_active_search_tunes_the_heatmap_and_keeps_the_best_feasible_path():
    problem = random_problem(20, seed=3, budget=2.5, p_f=0.1)
    generator = torch.Generator().manual_seed(0)
    batch = ProblemBatch.from_problems([problem], 50, generator)
    with torch.no_grad():
        heatmap = HeatmapModel().heatmap(batch)
    incumbent = BestFeasible(problem, generator, 10_000)
    tuned, iterations = active_search(batch, heatmap, MaxIterations(5), generator,
                                      num_rollouts=20, incumbent=incumbent)
    assert iterations == 5 and not torch.equal(tuned, heatmap) and not tuned.requires_grad
    assert incumbent.meets_pf and len(incumbent.seen) > 1
    problem.check_path(incumbent.best)
    assert incumbent.estimate(incumbent.best).probability <= problem.p_f
    _, timed = active_search(batch, heatmap, MaxRuntime(0.0), generator, num_rollouts=4)
    assert timed == 1


def test_best_feasible_falls_back_to_the_direct_path():
    problem = Problem.from_coordinates([[0, 0], [3, 0], [1, 0]], [0, 5, 1], 0, 2, budget=0.6,
                                       p_f=0.05)
    incumbent = BestFeasible(problem, torch.Generator(), 1000)
    assert not incumbent.meets_pf and incumbent.best == (0, 2)


def torchrun(tmp_path, out, epochs, ranks=2, resume=False):
    config = tmp_path / 'tiny.yaml'
    config.write_text('\n'.join(f'{k}: {v}' for k, v in TINY.items()) + f'\nepochs: {epochs}\n')
    command = [sys.executable, '-m', 'torch.distributed.run', '--standalone',
               f'--nproc-per-node={ranks}', '-m', 'nco2_ros.cli.train', '--config', str(config),
               '--seed', '3', '--out', str(out)] + (['--resume'] if resume else [])
    return subprocess.run(command, capture_output=True, text=True, timeout=300)


def test_two_ranks_train_data_parallel_and_resume_exactly(tmp_path):
    straight = torchrun(tmp_path, tmp_path / 'a', epochs=2)
    assert straight.returncode == 0, straight.stderr
    assert straight.stdout.count('weights:') == 1
    assert torchrun(tmp_path, tmp_path / 'b', epochs=1).returncode == 0
    resumed = torchrun(tmp_path, tmp_path / 'b', epochs=2, resume=True)
    assert resumed.returncode == 0, resumed.stderr
    for p, q in zip(load_model(tmp_path / 'a' / 'model.pt').parameters(),
                    load_model(tmp_path / 'b' / 'model.pt').parameters()):
        assert torch.equal(p, q)
    state = torch.load(tmp_path / 'b' / 'checkpoint.pt', weights_only=False)
    assert state['world_size'] == 2 and state['epoch'] == 2
    (torch_0, numpy_0), (torch_1, numpy_1) = state['rank_rngs']
    assert not torch.equal(torch_0, torch_1) and numpy_0 != numpy_1  # graphs of their own
    rows = list(csv.DictReader((tmp_path / 'b' / 'log.csv').open()))
    assert [r['epoch'] for r in rows] == ['1', '2']
    # The averaged gradients of two ranks' graphs are not one rank's.
    alone = train(TrainConfig(epochs=2, **TINY), seed=3, out_dir=tmp_path / 'c', progress=False)
    assert any(not torch.equal(p, q) for p, q in zip(
        load_model(alone).parameters(), load_model(tmp_path / 'a' / 'model.pt').parameters()))
    with pytest.raises(ValueError, match='written by 2 ranks, not 1'):
        train(TrainConfig(epochs=3, **TINY), seed=3, out_dir=tmp_path / 'b', resume=True,
              progress=False)


def test_training_on_a_mix_of_families_and_sizes(tmp_path):
    config = TrainConfig(epochs=1, family='mixed', sizes=[8, 12], **TINY)
    assert config.sizes == (8, 12)
    weights = train(config, seed=4, out_dir=tmp_path / 'mix', progress=False)
    assert load_model(weights).num_parameters() > 0
    with pytest.raises(ValueError, match='family must be one of'):
        TrainConfig(family='spiral')
    with pytest.raises(ValueError, match='sizes must be integers >= 3'):
        TrainConfig(sizes=[2])


def test_training_on_candidate_graphs(tmp_path):
    config = TrainConfig(epochs=1, candidates=4, sizes=[12, 40], **TINY)
    weights = train(config, seed=6, out_dir=tmp_path / 'sparse', progress=False)
    trained = load_model(weights)
    assert any(not torch.equal(p, q) for p, q in zip(
        trained.parameters(), load_model(PAPER_WEIGHTS).parameters()))
    with open(tmp_path / 'sparse' / 'log.csv') as handle:
        assert len(list(csv.DictReader(handle))) == 1
    with pytest.raises(ValueError, match='candidates must be an integer >= 1 or null'):
        TrainConfig(candidates=0)


def test_fine_tuning_starts_from_the_given_weights(tmp_path):
    frozen = dict(TINY, lr=0.0, weight_decay=0.0)  # no step moves the weights
    weights = train(TrainConfig(epochs=1, init_weights='paper', **frozen), seed=5,
                    out_dir=tmp_path / 'tuned', progress=False)
    shipped, tuned = load_model(PAPER_WEIGHTS).state_dict(), load_model(weights).state_dict()
    assert all(torch.equal(shipped[name], tuned[name]) for name in shipped)
    small = ModelConfig(node_dim=8, edge_dim=4, num_heads=2, num_layers=1)
    with pytest.raises(ValueError, match='init_weights default: its model'):
        train(TrainConfig(epochs=1, init_weights='default', model=small, **frozen), seed=5,
              out_dir=tmp_path / 'other', progress=False)
    with pytest.raises(ValueError, match='model weights not found'):
        train(TrainConfig(epochs=1, init_weights=str(tmp_path / 'none.pt'), **frozen), seed=5,
              out_dir=tmp_path / 'missing', progress=False)


@pytest.mark.skipif(torch.cuda.is_available(), reason='this machine has a CUDA GPU')
def test_training_on_a_gpu_that_is_not_there_is_a_one_line_error(tmp_path, capsys):
    config = tmp_path / 'tiny.yaml'
    config.write_text('\n'.join(f'{k}: {v}' for k, v in TINY.items()) + '\nepochs: 1\n')
    assert train_main(['--config', str(config), '--seed', '0', '--out', str(tmp_path / 'g'),
                       '--device', 'cuda']) == 2
    assert 'device cuda: torch' in capsys.readouterr().err
    assert not (tmp_path / 'g').exists()
    with pytest.raises(ValueError, match="device must be 'cpu' or 'cuda'"):
        train(TrainConfig(**TINY), seed=0, out_dir=tmp_path / 't', device='tpu')
