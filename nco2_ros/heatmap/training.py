"""
RL pre-training of the heatmap model (Algorithm 2) and its evaluation during training.

The model trains on the CPU or a CUDA GPU (``device``); the walk always runs on
the CPU (a compiled kernel), the heatmap copied to it and the chosen steps back.
Data-parallel under ``torchrun`` (``torch.distributed``: gloo on the CPU, NCCL on
GPUs, one GPU per rank): every rank draws its own graphs, DistributedDataParallel
averages the gradients, so one step learns from ``world_size x batch_size``
graphs; rank 0 evaluates, logs and writes checkpoints (with every rank's random
streams, so resume continues each of them).  Rank 0 of a run draws exactly what
a single-process run of the same seed draws.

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
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel
from tqdm import tqdm
import yaml

from nco2_ros.instances.datasets import EVALUATION_DATASETS, load_dataset
from nco2_ros.instances.generate import FAMILIES, random_problems
from nco2_ros.heatmap.heuristics import baseline_heatmap
from nco2_ros.heatmap.losses import objective_loss, OBJECTIVES
from nco2_ros.heatmap.network import (DEFAULT_WEIGHTS, HeatmapModel, initialize, load_model,
                                      model_inputs, ModelConfig, PAPER_WEIGHTS, save_model)
from nco2_ros.heatmap.walk import construct, ProblemBatch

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
    family: str = 'uniform'  # training graphs: a family of nco2_ros.instances.generate
    sizes: tuple[int, ...] = ()  # vertex counts drawn per step (a size mix); () = num_vertices
    # Train on candidate graphs: each vertex's this many nearest and the goal (None: dense).
    candidates: int | None = None
    # Fine-tuning: start from these weights ('paper': the package's nco2_pop.pt, 'default':
    # its default model, or a file) instead of a fresh initialization; '' = fresh.
    init_weights: str = ''
    model: ModelConfig = field(default_factory=ModelConfig)

    def __post_init__(self) -> None:
        if self.objective not in OBJECTIVES:
            raise ValueError(f'objective must be one of {", ".join(OBJECTIVES)}')
        if self.family not in FAMILIES:
            raise ValueError(f'family must be one of {", ".join(FAMILIES)}')
        object.__setattr__(self, 'sizes', tuple(self.sizes))  # YAML gives a list
        if not isinstance(self.init_weights, str):
            raise ValueError(f"init_weights must be a path, 'paper' or 'default', "
                             f"got {self.init_weights!r}")
        if any(isinstance(n, bool) or not isinstance(n, int) or n < 3 for n in self.sizes):
            raise ValueError(f'sizes must be integers >= 3, got {list(self.sizes)}')
        if self.candidates is not None and (isinstance(self.candidates, bool) or not isinstance(
                self.candidates, int) or self.candidates < 1):
            raise ValueError(f'candidates must be an integer >= 1 or null, '
                             f'got {self.candidates!r}')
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


@functools.lru_cache(maxsize=2)
def evaluation_sets(candidates: int | None = None) -> tuple[EvaluationSet, ...]:
    """
    Load the four stored datasets with fixed cost samples (once per process; read-only).

    ``candidates``: as candidate graphs, for a model trained on such graphs.
    """
    generator = torch.Generator().manual_seed(EVAL_SEED)
    return tuple(EvaluationSet(spec.name, ProblemBatch.from_problems(
        load_dataset(spec), 100, generator, candidates=candidates))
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
        heatmap = baseline_heatmap(batch.rewards, batch.costs, batch.neighbours)
        rollouts = construct(batch, heatmap, num_rollouts, generator, greedy=True)
        results[evaluation.name] = float(rollouts.rewards.max(-1).values.mean())
    return results


def train(config: TrainConfig, seed: int, out_dir: str | Path, resume: bool = False,
          progress: bool = True, device: str = 'cpu') -> Path:
    """
    Train with ``config`` from ``seed``; returns the path of the final weights.

    ``out_dir`` receives ``checkpoint.pt`` after every epoch (model, optimizer and RNG
    states: ``resume`` continues from it), ``log.csv`` (one row per epoch), ``baseline.json``
    (the baseline heuristic on the evaluation datasets) and ``model.pt``.  Started by
    ``torchrun`` (``WORLD_SIZE`` > 1), it trains data-parallel (see the module docstring).
    ``device``: ``'cpu'`` or ``'cuda'`` (under torchrun, GPU ``LOCAL_RANK``); ValueError
    when there is no such GPU.
    """
    where = training_device(device)
    rank, world_size, joined = _join_process_group('nccl' if where.type == 'cuda' else 'gloo')
    lead = rank == 0
    try:
        return _train(config, seed, Path(out_dir), resume, progress and lead, rank, world_size,
                      where)
    finally:
        if joined:
            dist.destroy_process_group()


def training_device(device: str) -> torch.device:
    """Return the device this process trains on; ValueError if ``device`` names none here."""
    if device == 'cpu':
        return torch.device('cpu')
    if device != 'cuda':
        raise ValueError(f"device must be 'cpu' or 'cuda', got {device!r}")
    if not torch.cuda.is_available():
        raise ValueError(f'device cuda: torch {torch.__version__} finds no CUDA GPU here')
    index = int(os.environ.get('LOCAL_RANK', '0'))
    if index >= torch.cuda.device_count():
        raise ValueError(f'device cuda: rank {index} needs GPU {index}, '
                         f'there are {torch.cuda.device_count()}')
    torch.cuda.set_device(index)  # NCCL's collectives use the current device
    return torch.device('cuda', index)


def _join_process_group(backend: str) -> tuple[int, int, bool]:
    """Return (rank, world size, whether this call joined the group) from torchrun's env."""
    world_size = int(os.environ.get('WORLD_SIZE', '1'))
    if world_size == 1:
        return 0, 1, False
    if dist.is_initialized():
        return dist.get_rank(), dist.get_world_size(), False
    dist.init_process_group(backend=backend)  # env:// from torchrun
    return dist.get_rank(), dist.get_world_size(), True


def _rank_streams(seed: int, rank: int) -> tuple[torch.Generator, np.random.Generator]:
    """Random streams of a rank > 0: its own graphs and samples, derived from the seed."""
    sequence = np.random.SeedSequence([seed, rank])
    torch_seed = int(sequence.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))
    return torch.Generator().manual_seed(torch_seed), np.random.default_rng(sequence)


def _train(config: TrainConfig, seed: int, out_dir: Path, resume: bool, progress: bool,
           rank: int, world_size: int, device: torch.device) -> Path:
    lead = rank == 0
    checkpoint_path = out_dir / 'checkpoint.pt'
    log_path = out_dir / 'log.csv'
    if lead:
        out_dir.mkdir(parents=True, exist_ok=True)
    model = HeatmapModel(config.model)
    generator = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    start_epoch, elapsed = 0, 0.0
    state = None  # a checkpoint to resume from
    if resume and checkpoint_path.exists():
        state = torch.load(checkpoint_path, map_location='cpu', weights_only=False)
        # Only the number of epochs may change, to extend a run.
        if ({**state['config'], 'epochs': 0} != {**asdict(config), 'epochs': 0}
                or state['seed'] != seed):
            raise ValueError(f'{checkpoint_path} was written with another config or seed')
        if state.get('world_size', 1) != world_size:
            raise ValueError(f'{checkpoint_path} was written by {state.get("world_size", 1)} '
                             f'ranks, not {world_size}: its random streams cannot continue')
        model.load_state_dict(state['model'])
        torch_state, numpy_state = state['rank_rngs'][rank] if world_size > 1 else (
            state['torch_rng'], state['numpy_rng'])
        generator.set_state(torch_state)
        rng.bit_generator.state = numpy_state
        start_epoch, elapsed = state['epoch'], state['elapsed']
    else:
        if lead:
            log_path.unlink(missing_ok=True)  # a fresh run must not append to an old log
        initialize(model, generator)  # the same weights on every rank
        if config.init_weights:
            model.load_state_dict(_initial_weights(config).state_dict())
        if rank > 0:
            generator, rng = _rank_streams(seed, rank)
    # Weights are drawn (from the CPU generator) or loaded first, then moved; the optimizer's
    # state is loaded after the move, so it lands where the parameters are.
    model.to(device)
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr,
                                  weight_decay=config.weight_decay)
    if state is not None:
        optimizer.load_state_dict(state['optimizer'])
    # Static graph: the last layer's node update never reaches the heatmap, so its
    # parameters get no gradient, the same ones every step.
    gpus = [device.index] if device.type == 'cuda' else None  # DDP: this rank's one GPU
    trained = (DistributedDataParallel(model, device_ids=gpus, static_graph=True)
               if world_size > 1 else model)

    sets = ()
    if lead:
        (out_dir / 'run.json').write_text(json.dumps(
            {'objective': config.objective, 'seed': seed, 'world_size': world_size,
             'device': device.type, 'config': asdict(config)}, indent=1))
        sets = evaluation_sets(config.candidates)
        baseline_path = out_dir / 'baseline.json'
        if not baseline_path.exists():
            baseline_path.write_text(json.dumps(evaluate_baseline(sets, config.eval_rollouts)))
        columns = ['epoch', 'steps', 'elapsed_s', 'loss', 'train_best_score'] + [
            s.name for s in sets]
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
            size = (int(rng.choice(config.sizes)) if config.sizes  # one size per step: a batch
                    else config.num_vertices)
            problems = random_problems(config.batch_size, size, rng, family=config.family)
            batch = ProblemBatch.from_problems(problems, config.num_samples, generator,
                                               candidates=config.candidates)
            heatmap = trained(*(t.to(device) for t in model_inputs(batch)))  # (B, N, W)
            rollouts = construct(batch, heatmap, config.num_rollouts, generator)
            loss, scores = objective_loss(config.objective, rollouts, heatmap, batch.p_f)
            optimizer.zero_grad()
            loss.backward()  # with DDP: gradients averaged over the ranks
            torch.nn.utils.clip_grad_value_(model.parameters(), config.grad_clip_value)
            optimizer.step()
            losses.append(loss.item())
            best_scores.append(float(scores.max(-1).values.mean()))
            bar.update()
            bar.set_postfix(score=f'{best_scores[-1]:.3f}')
        streams = [(generator.get_state(), rng.bit_generator.state)]
        if world_size > 1:
            streams = [None] * world_size
            dist.all_gather_object(streams, (generator.get_state(), rng.bit_generator.state))
        if not lead:
            continue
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
            'torch_rng': streams[0][0], 'numpy_rng': streams[0][1],
            'world_size': world_size, 'rank_rngs': streams,
        }, checkpoint_path)
    bar.close()
    weights = out_dir / 'model.pt'
    if lead:
        save_model(model, weights, objective=config.objective, seed=seed,
                   epochs=config.epochs, train_seconds=round(elapsed, 1),
                   config=asdict(config), world_size=world_size)
    if world_size > 1:
        dist.barrier()  # model.pt exists on return, on every rank
    return weights


def _initial_weights(config: TrainConfig) -> HeatmapModel:
    """Load ``config.init_weights``; ValueError if its architecture is not ``config.model``."""
    source = {'paper': PAPER_WEIGHTS, 'default': DEFAULT_WEIGHTS}.get(config.init_weights,
                                                                      config.init_weights)
    loaded = load_model(source)
    if loaded.config != config.model:
        raise ValueError(f'init_weights {config.init_weights}: its model {asdict(loaded.config)} '
                         f'is not the config\'s {asdict(config.model)}')
    return loaded


def _atomic_save(state: dict, path: Path) -> None:
    # A kill during the write must not destroy the previous checkpoint.
    partial = path.with_suffix('.partial')
    torch.save(state, partial)
    os.replace(partial, path)
