"""PNG figures of planned paths."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use('Agg')  # files only; never needs a display

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from nco2_ros.problem import Problem  # noqa: E402


def plot_path(problem: Problem, path: Sequence[int], output: str | Path, title: str = '') -> Path:
    """Draw the vertices (size ~ reward), the path, start (red) and goal (green) to a PNG."""
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    figure, axes = plt.subplots(figsize=(7, 6), dpi=120)
    draw_path(axes, problem, path, title or problem.name)
    axes.legend(loc='best', fontsize=8)
    figure.tight_layout()
    figure.savefig(output)
    plt.close(figure)
    return output


def draw_path(axes, problem: Problem, path: Sequence[int], title: str) -> None:
    """Draw one path on matplotlib ``axes`` (for figures with several panels)."""
    if problem.coordinates is None:
        raise ValueError('plotting needs a problem with coordinates')
    xy = problem.coordinates
    sizes = 8.0 + 40.0 * problem.rewards / max(float(problem.rewards.max()), 1e-12)
    axes.scatter(xy[:, 0], xy[:, 1], s=sizes, c='0.6', zorder=1, label='vertex (size ~ reward)')
    nodes = np.asarray(path)
    axes.plot(xy[nodes, 0], xy[nodes, 1], '-', color='tab:blue', lw=1.4, zorder=2, label='path')
    axes.scatter(xy[nodes[1:-1], 0], xy[nodes[1:-1], 1], s=sizes[nodes[1:-1]], c='tab:blue',
                 zorder=3)
    axes.scatter(*xy[problem.start], s=90, c='red', marker='o', zorder=4, label='start')
    axes.scatter(*xy[problem.goal], s=90, c='green', marker='s', zorder=4, label='goal')
    axes.set_aspect('equal', adjustable='datalim')
    axes.set_title(title)
