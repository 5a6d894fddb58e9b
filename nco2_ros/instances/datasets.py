"""The paper's four evaluation datasets, generated once from fixed seeds and stored as files."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nco2_ros.instances.generate import random_problems
from nco2_ros.core.problem import Problem

DATA_DIR = Path(__file__).parents[1] / 'data'


@dataclass(frozen=True)
class DatasetSpec:
    name: str
    count: int
    num_vertices: int
    budget: float
    p_f: float
    seed: int


EVALUATION_DATASETS = (
    DatasetSpec('n50_b1.5_pf0.1', 50, 50, 1.5, 0.1, seed=1050),
    DatasetSpec('n50_b2_pf0.05', 50, 50, 2.0, 0.05, seed=2050),
    DatasetSpec('n100_b1.5_pf0.1', 25, 100, 1.5, 0.1, seed=1100),
    DatasetSpec('n100_b2_pf0.05', 25, 100, 2.0, 0.05, seed=2100),
)


def dataset_path(spec: DatasetSpec, directory: Path = DATA_DIR) -> Path:
    return directory / f'{spec.name}.npz'


def write_dataset(spec: DatasetSpec, directory: Path = DATA_DIR) -> Path:
    """Generate ``spec`` from its seed and store coordinates, rewards, start and goal."""
    problems = random_problems(spec.count, spec.num_vertices, spec.seed, spec.budget, spec.p_f)
    path = dataset_path(spec, directory)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        path,
        coordinates=np.stack([p.coordinates for p in problems]),
        rewards=np.stack([p.rewards for p in problems]),
        start=np.array([p.start for p in problems]),
        goal=np.array([p.goal for p in problems]),
        budget=spec.budget,
        p_f=spec.p_f,
        seed=spec.seed,
    )
    return path


def load_dataset(spec: DatasetSpec, directory: Path = DATA_DIR) -> list[Problem]:
    """Load the stored problems of ``spec``."""
    path = dataset_path(spec, directory)
    if not path.is_file():
        raise ValueError(f'evaluation dataset not found: {path}')
    with np.load(path) as data:
        return [
            Problem.from_coordinates(
                data['coordinates'][i], data['rewards'][i], int(data['start'][i]),
                int(data['goal'][i]), budget=float(data['budget']), p_f=float(data['p_f']),
                name=f'{spec.name}/{i}',
            )
            for i in range(len(data['start']))
        ]
