import numpy as np
import pytest
import torch

from nco2_ros.instances.generate import random_problems
from nco2_ros.heatmap.losses import objective_loss, population_loss, reinforce_baseline_loss
from nco2_ros.heatmap.network import (DEFAULT_WEIGHTS, features, HeatmapModel, initialize,
                                      load_model, ModelConfig, PAPER_WEIGHTS, save_model)
from nco2_ros.heatmap.walk import construct, ProblemBatch


def generator(seed=0):
    return torch.Generator().manual_seed(seed)


def batch_of(count, n, seed=0, **kwargs):
    return ProblemBatch.from_problems(random_problems(count, n, seed=seed, **kwargs), 50,
                                      generator(seed))


def test_parameter_count_with_the_paper_sizes():
    # The paper reports 108,458; the difference is in layers it does not describe.
    assert HeatmapModel().num_parameters() == 107_945


@pytest.mark.parametrize('n', [5, 23])
def test_heatmap_has_one_logit_per_edge_for_any_graph_size(n):
    heatmap = HeatmapModel().heatmap(batch_of(2, n))
    assert heatmap.shape == (2, n, n) and torch.isfinite(heatmap).all()


def test_features_follow_the_paper():
    batch = batch_of(3, 6, budget=2.0, p_f=0.07)
    nodes, edges = features(batch)
    assert nodes.shape == (3, 6, 3) and edges.shape == (3, 6, 6, 4)
    assert nodes[..., 0].min() == 0 and nodes[..., 0].max() == 1  # min-max normalized reward
    assert torch.equal(nodes[..., 1].argmax(-1), batch.start)
    assert torch.equal(nodes[..., 2].argmax(-1), batch.goal)
    torch.testing.assert_close(edges[..., 0], batch.costs.mean(-1) / 2.0)
    assert torch.allclose(edges[..., 1], torch.tensor(0.07))
    i = 1
    assert edges[i, batch.start[i], :, 2].eq(1).all() and edges[i, :, :, 2].sum() == 6
    assert edges[i, :, batch.goal[i], 3].eq(1).all() and edges[i, :, :, 3].sum() == 6


def test_heatmap_is_equivariant_to_vertex_order():
    batch = batch_of(1, 8, seed=3)
    order = torch.randperm(8, generator=generator())
    inverse = order.argsort()
    permuted = ProblemBatch.from_tensors(
        rewards=batch.rewards[:, order], start=inverse[batch.start], goal=inverse[batch.goal],
        p_f=batch.p_f, costs=batch.costs[:, order][:, :, order], budgets=batch.budgets)
    model = HeatmapModel()
    with torch.no_grad():
        torch.testing.assert_close(model.heatmap(permuted)[0],
                                   model.heatmap(batch)[0][order][:, order], atol=1e-5, rtol=0)


def test_the_model_on_kept_edges_is_the_dense_model_read_at_them():
    batch = batch_of(2, 9, seed=6)
    model = load_model()
    nodes, edges = features(batch)
    with torch.no_grad():
        everyone = model(nodes, edges, torch.arange(9).expand(2, 9, 9))
        torch.testing.assert_close(everyone, model(nodes, edges), atol=1e-5, rtol=0)
    sparse = ProblemBatch.from_problems(random_problems(2, 9, seed=6), 50, generator(6),
                                        candidates=3)
    with torch.no_grad():
        heatmap = model.heatmap(sparse)
    assert heatmap.shape == (2, 9, 4) and torch.isfinite(heatmap).all()
    _, edges = features(sparse)
    assert edges[..., -1, 3].eq(1).all() and edges[..., :-1, 3].eq(0).all()  # goal edge last
    torch.testing.assert_close(edges[..., 0], sparse.costs.mean(-1) / sparse.budgets.mean(-1)
                               .view(2, 1, 1))


def test_initialization_is_reproducible_from_a_generator():
    a, b = HeatmapModel(), HeatmapModel()
    initialize(a, generator(4))
    initialize(b, generator(4))
    for p, q in zip(a.parameters(), b.parameters()):
        assert torch.equal(p, q)


def test_save_and_load_round_trip(tmp_path):
    model = HeatmapModel()
    path = save_model(model, tmp_path / 'w.pt', seed=1)
    loaded = load_model(path)
    batch = batch_of(1, 7)
    with torch.no_grad():
        assert torch.equal(model.heatmap(batch), loaded.heatmap(batch))


def test_missing_or_corrupt_weights_name_the_file(tmp_path):
    with pytest.raises(ValueError, match='not found: .*nothing.pt'):
        load_model(tmp_path / 'nothing.pt')
    corrupt = tmp_path / 'corrupt.pt'
    corrupt.write_bytes(b'not a torch file')
    with pytest.raises(ValueError, match='cannot load model weights from .*corrupt.pt'):
        load_model(corrupt)


def test_weights_with_nan_or_wrong_shapes_are_refused(tmp_path):
    model = HeatmapModel(ModelConfig())
    with torch.no_grad():
        next(model.parameters()).fill_(float('nan'))
    with pytest.raises(ValueError, match='not finite'):
        load_model(save_model(model, tmp_path / 'nan.pt'))
    saved = torch.load(save_model(HeatmapModel(ModelConfig()), tmp_path / 'ok.pt'),
                       weights_only=True)
    name = next(iter(saved['state_dict']))
    saved['state_dict'][name] = torch.zeros(3, 1)
    torch.save(saved, tmp_path / 'shape.pt')
    with pytest.raises(ValueError, match='cannot load model weights from .*shape.pt'):
        load_model(tmp_path / 'shape.pt')


def test_shipped_weights_load():
    default, paper = load_model(), load_model(PAPER_WEIGHTS)
    assert default.num_parameters() == paper.num_parameters() == 107_945
    assert DEFAULT_WEIGHTS.name == 'nco2_fields.pt' and PAPER_WEIGHTS.name == 'nco2_pop.pt'


def test_reinforce_with_mean_baseline():
    scores = torch.tensor([[1.0, 3.0]])
    log_probs = torch.zeros(1, 2, requires_grad=True)
    reinforce_baseline_loss(scores, log_probs).backward()
    # advantage (-1, +1); loss = -mean(adv * log p): gradient -adv / 2
    assert log_probs.grad.tolist() == [[0.5, -0.5]]


def test_population_loss_uses_best_minus_second_best():
    scores = torch.tensor([[1.0, 5.0, 4.0], [2.0, 2.0, 0.0]])
    best_log_probs = torch.zeros(2, requires_grad=True)
    population_loss(scores, best_log_probs).backward()
    assert best_log_probs.grad.tolist() == [-0.5, 0.0]  # -(5 - 4) / 2; a tie gives nothing


@pytest.mark.parametrize('objective', ['reinforce_b', 'reinforce_pop'])
def test_objectives_give_finite_gradients_to_the_network(objective):
    batch = batch_of(2, 10)
    model = HeatmapModel()
    heatmap = model.heatmap(batch)
    rollouts = construct(batch, heatmap, 8, generator())
    loss, scores = objective_loss(objective, rollouts, heatmap, batch.p_f)
    assert scores.shape == (2, 8)
    loss.backward()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)
    with pytest.raises(ValueError, match='objective'):
        objective_loss('sgd', rollouts, heatmap, batch.p_f)


def test_population_objective_differentiates_only_the_best_path():
    batch = batch_of(1, 10)
    heatmap = torch.zeros(1, 10, 10, requires_grad=True)
    rollouts = construct(batch, heatmap, 6, generator())
    loss, scores = objective_loss('reinforce_pop', rollouts, heatmap, batch.p_f)
    loss.backward()
    best = rollouts.path(0, int(scores.argmax()))
    rows_with_gradient = set(heatmap.grad[0].abs().sum(-1).nonzero().flatten().tolist())
    assert rows_with_gradient <= set(best[:-1])
    assert np.isfinite(loss.item())


@pytest.mark.parametrize('objective', ['reinforce_b', 'reinforce_pop'])
def test_a_model_off_the_cpu_gets_its_heatmap_and_gradients_where_it_is(objective):
    # No GPU here: the meta device stands in for one. Every tensor the model, the loss and
    # the backward pass combine must be moved to it, or torch refuses to mix devices.
    batch = batch_of(2, 10)
    model = HeatmapModel().to('meta')
    assert model.heatmap(batch).device.type == 'meta'
    on_cpu = torch.zeros(2, 10, 10, requires_grad=True)
    rollouts = construct(batch, on_cpu, 8, generator())  # the walk runs on the CPU
    heatmap = torch.zeros(2, 10, 10, device='meta', requires_grad=True)
    loss, scores = objective_loss(objective, rollouts, heatmap, batch.p_f)
    assert loss.device.type == 'meta' and scores.device.type == 'cpu'
    loss.backward()
    assert heatmap.grad.shape == (2, 10, 10)
