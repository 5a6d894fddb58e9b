"""
RL pre-training of the heatmap model (Algorithm 2) and its evaluation during training.

Shapes: B instances per step, K paths per instance, N vertices, S cost samples.
"""

from __future__ import annotations

import csv
from dataclasses import asdict, dataclass, field, fields
import functools
import json
import os
from pathlib import Path
import time
from typing import Sequence

import numpy as np
import torch
from tqdm import tqdm
import yaml

from nco2_ros.datasets import EVALUATION_DATASETS, load_dataset
from nco2_ros.generate import random_problems
from nco2_ros.heuristics import baseline_heatmap
from nco2_ros.losses import objective_loss, OBJECTIVES
from nco2_ros.model import HeatmapModel, initialize, ModelConfig, save_model
from nco2_ros.walk import construct, ProblemBatch

EVAL_SEED = 12345  # cost samples and path sampling of the evaluation: the same every epoch


@dataclass(frozen=True)
class TrainConfig:
    """The paper's training setup by default (section "Training Setup")."""

    objective: str = 'reinforce_pop'
    num_vertices: int = 50
    epochs: int = 100
    steps_per_epoch: int = 50
    batch_size: int = 32
    num_rollouts: int = 100
    num_samples: int = 100
    lr: float = 1e-3
    weight_decay: float = 0.01  # AdamW's default
    grad_clip_value: float = 0.5
    eval_rollouts: int = 100
    model: ModelConfig = field(default_factory=ModelConfig)

    def __post_init__(self) -> None:
        if self.objective not in OBJECTIVES:
            raise ValueError(f'objective must be one of {", ".join(OBJECTIVES)}')
        for f in fields(self):
            value = getattr(self, f.name)
            if f.type == 'int' and (not isinstance(value, int) or value < 1):
                raise ValueError(f'{f.name} must be an integer >= 1, got {value!r}')
            if f.type == 'float' and not (isinstance(value, (int, float)) and value >= 0):
                raise ValueError(f'{f.name} must be a number >= 0, got {value!r}')

    @classmethod
    def from_yaml(cls, path: str | Path, **overrides) -> TrainConfig:
        """Read a YAML file of TrainConfig fields (``model:`` holds ModelConfig fields)."""
        data = yaml.safe_load(Path(path).read_text()) or {}
        if not isinstance(data, dict):
            raise ValueError(f'{path}: expected a mapping of training options')
        data.update({k: v for k, v in overrides.items() if v is not None})
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f'{path}: unknown options {", ".join(sorted(unknown))}')
        model = data.pop('model', None) or {}
        try:
            return cls(model=ModelConfig(**model), **data)
        except TypeError as error:
            raise ValueError(f'{path}: {error}') from None


@dataclass(frozen=True)
class EvaluationSet:
    name: str
    batch: ProblemBatch


@functools.lru_cache(maxsize=1)
def evaluation_sets() -> tuple[EvaluationSet, ...]:
    """Load the four stored datasets with fixed cost samples (once per process; read-only)."""
    generator = torch.Generator().manual_seed(EVAL_SEED)
    return tuple(EvaluationSet(spec.name, ProblemBatch.from_problems(load_dataset(spec), 100,
                                                                     generator))
                 for spec in EVALUATION_DATASETS)


def evaluate(model: HeatmapModel, sets: Sequence[EvaluationSet], num_rollouts: int = 100
             ) -> dict[str, float]:
    """Mean over each dataset's graphs of the best reward among ``num_rollouts`` sampled paths."""
    generator = torch.Generator().manual_seed(EVAL_SEED)
    results = {}
    with torch.no_grad():
        for evaluation in sets:
            heatmap = model.heatmap(evaluation.batch)
            rollouts = construct(evaluation.batch, heatmap, num_rollouts, generator)
            results[evaluation.name] = float(rollouts.rewards.max(-1).values.mean())
    return results


def evaluate_baseline(sets: Sequence[EvaluationSet], num_rollouts: int = 100) -> dict[str, float]:
    """Measure the paper's baseline the same way: best of ``num_rollouts`` greedy paths."""
    generator = torch.Generator().manual_seed(EVAL_SEED)
    results = {}
    for evaluation in sets:
        batch = evaluation.batch
        heatmap = baseline_heatmap(batch.rewards, batch.costs)
        rollouts = construct(batch, heatmap, num_rollouts, generator, greedy=True)
        results[evaluation.name] = float(rollouts.rewards.max(-1).values.mean())
    return results


def train(config: TrainConfig, seed: int, out_dir: str | Path, resume: bool = False,
          progress: bool = True) -> Path:
    """
    Train with ``config`` from ``seed``; returns the path of the final weights.

    ``out_dir`` receives ``checkpoint.pt`` after every epoch (model, optimizer and RNG
    states: ``resume`` continues from it), ``log.csv`` (one row per epoch), ``baseline.json``
    (the baseline heuristic on the evaluation datasets) and ``model.pt``.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    checkpoint_path = out_dir / 'checkpoint.pt'
    log_path = out_dir / 'log.csv'
    model = HeatmapModel(config.model)
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr,
                                  weight_decay=config.weight_decay)
    generator = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    start_epoch, elapsed = 0, 0.0
    if resume and checkpoint_path.exists():
        state = torch.load(checkpoint_path, map_location='cpu', weights_only=False)
        # Only the number of epochs may change, to extend a run.
        if ({**state['config'], 'epochs': 0} != {**asdict(config), 'epochs': 0}
                or state['seed'] != seed):
            raise ValueError(f'{checkpoint_path} was written with another config or seed')
        model.load_state_dict(state['model'])
        optimizer.load_state_dict(state['optimizer'])
        generator.set_state(state['torch_rng'])
        rng.bit_generator.state = state['numpy_rng']
        start_epoch, elapsed = state['epoch'], state['elapsed']
    else:
        log_path.unlink(missing_ok=True)  # a fresh run must not append to an old log
        initialize(model, generator)

    (out_dir / 'run.json').write_text(json.dumps(
        {'objective': config.objective, 'seed': seed, 'config': asdict(config)}, indent=1))
    sets = evaluation_sets()
    baseline_path = out_dir / 'baseline.json'
    if not baseline_path.exists():
        baseline_path.write_text(json.dumps(evaluate_baseline(sets, config.eval_rollouts)))
    columns = ['epoch', 'steps', 'elapsed_s', 'loss', 'train_best_score'] + [s.name for s in sets]
    if not log_path.exists():
        with log_path.open('w', newline='') as handle:
            csv.writer(handle).writerow(columns)

    total_steps = config.epochs * config.steps_per_epoch
    bar = tqdm(total=total_steps, initial=start_epoch * config.steps_per_epoch,
               desc=f'train {config.objective}', disable=not progress, unit='step')
    for epoch in range(start_epoch, config.epochs):
        tick = time.perf_counter()
        losses, best_scores = [], []
        model.train()
        for _ in range(config.steps_per_epoch):
            problems = random_problems(config.batch_size, config.num_vertices, rng)
            batch = ProblemBatch.from_problems(problems, config.num_samples, generator)
            heatmap = model.heatmap(batch)
            rollouts = construct(batch, heatmap, config.num_rollouts, generator)
            loss, scores = objective_loss(config.objective, rollouts, heatmap, batch.p_f)
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_value_(model.parameters(), config.grad_clip_value)
            optimizer.step()
            losses.append(loss.item())
            best_scores.append(float(scores.max(-1).values.mean()))
            bar.update()
            bar.set_postfix(score=f'{best_scores[-1]:.3f}')
        model.eval()
        results = evaluate(model, sets, config.eval_rollouts)
        elapsed += time.perf_counter() - tick
        with log_path.open('a', newline='') as handle:
            csv.writer(handle).writerow(
                [epoch + 1, (epoch + 1) * config.steps_per_epoch, f'{elapsed:.1f}',
                 f'{np.mean(losses):.6f}', f'{np.mean(best_scores):.4f}']
                + [f'{results[s.name]:.4f}' for s in sets])
        _atomic_save({
            'epoch': epoch + 1, 'elapsed': elapsed, 'seed': seed, 'config': asdict(config),
            'model': model.state_dict(), 'optimizer': optimizer.state_dict(),
            'torch_rng': generator.get_state(), 'numpy_rng': rng.bit_generator.state,
        }, checkpoint_path)
    bar.close()
    return save_model(model, out_dir / 'model.pt', objective=config.objective, seed=seed,
                      epochs=config.epochs, train_seconds=round(elapsed, 1),
                      config=asdict(config))


def _atomic_save(state: dict, path: Path) -> None:
    # A kill during the write must not destroy the previous checkpoint.
    partial = path.with_suffix('.partial')
    torch.save(state, partial)
    os.replace(partial, path)
