"""PNG figures of planned paths."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use('Agg')  # files only; never needs a display

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from nco2_ros.core.problem import Problem  # noqa: E402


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


def plot_team(team, paths: Sequence[Sequence[int]], output: str | Path, title: str = '') -> Path:
    """Draw a fleet's sites (size ~ reward), each robot's path in its colour and its depots."""
    first = team.robots[0]
    if first.coordinates is None:
        raise ValueError('plotting needs a problem with coordinates')
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    xy = first.coordinates
    rewards = np.max([robot.rewards for robot in team.robots], axis=0)
    sizes = 8.0 + 40.0 * rewards / max(float(rewards.max()), 1e-12)
    figure, axes = plt.subplots(figsize=(8, 6.5), dpi=120)
    axes.scatter(xy[:, 0], xy[:, 1], s=sizes, c='0.7', zorder=1, label='site (size ~ reward)')
    colours = plt.get_cmap('tab10')
    for k, (name, robot, path) in enumerate(zip(team.names, team.robots, paths)):
        colour = colours(k % 10)
        nodes = np.asarray(path)
        reward = float(robot.rewards[nodes[1:]].sum())
        axes.plot(xy[nodes, 0], xy[nodes, 1], '-', color=colour, lw=1.4, zorder=2,
                  label=f'{name}: {len(nodes) - 2} sites, R = {reward:.2f}')
        axes.scatter(xy[nodes[1:-1], 0], xy[nodes[1:-1], 1], s=sizes[nodes[1:-1]], color=colour,
                     zorder=3)
        axes.scatter(*xy[robot.start], s=110, color=colour, marker='o', edgecolors='black',
                     zorder=4)
        axes.scatter(*xy[robot.goal], s=110, color=colour, marker='s', edgecolors='black',
                     zorder=4)
    axes.scatter([], [], s=110, c='white', marker='o', edgecolors='black', label='start')
    axes.scatter([], [], s=110, c='white', marker='s', edgecolors='black', label='goal')
    axes.set_xlabel('x')
    axes.set_ylabel('y')
    axes.set_aspect('equal', adjustable='datalim')
    axes.set_title(title or first.name, fontsize=9)
    axes.legend(loc='upper left', fontsize=7, bbox_to_anchor=(1.01, 1.0))
    figure.tight_layout()
    figure.savefig(output)
    plt.close(figure)
    return output


def draw_map(axes, grid) -> None:
    """Draw a drivable grid: obstacles black, inflation grey, free space white."""
    occupancy_map = grid.map
    height, width = occupancy_map.shape
    shade = np.where(grid.free, 1.0, 0.75)
    shade[occupancy_map.occupancy >= grid.settings.occupied_threshold] = 0.0
    x0, y0 = occupancy_map.origin
    size = occupancy_map.resolution
    extent = (x0, x0 + width * size, y0, y0 + height * size)
    axes.imshow(shade, origin='lower', extent=extent, cmap='gray', vmin=0.0, vmax=1.0,
                interpolation='nearest', zorder=0)


def plot_route(instance, path: Sequence[int], output: str | Path, title: str = '') -> Path:
    """Draw the map, every point (size ~ reward), the drivable route and its stops to a PNG."""
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    found = instance.geodesics
    figure, axes = plt.subplots(figsize=(8, 7), dpi=120)
    draw_map(axes, found.grid)
    placed = np.array([j.position if j.position is not None else point
                       for j, point in zip(found.joints, instance.points)])
    problem = instance.problem
    axes.scatter(placed[:, 0], placed[:, 1], s=12, c='0.5', zorder=1, label='site')
    if instance.unreachable:
        axes.scatter(placed[instance.unreachable, 0], placed[instance.unreachable, 1], s=40,
                     c='tab:red', marker='x', zorder=2, label='unreachable')
    route = instance.route(path)
    axes.plot(route[:, 0], route[:, 1], '-', color='tab:blue', lw=1.4, zorder=3,
              label='drivable route')
    stops = placed[[instance.vertices[v] for v in path[1:-1]]]
    axes.scatter(stops[:, 0], stops[:, 1], s=30, c='tab:blue', zorder=4, label='visited')
    axes.scatter(*placed[instance.vertices[problem.start]], s=90, c='red', zorder=5,
                 label='start')
    axes.scatter(*placed[instance.vertices[problem.goal]], s=90, c='green', marker='s',
                 zorder=5, label='goal')
    axes.set_aspect('equal')
    axes.set_title(title, fontsize=9)
    axes.legend(loc='upper left', fontsize=7, bbox_to_anchor=(1.01, 1.0))
    figure.tight_layout()
    figure.savefig(output)
    plt.close(figure)
    return output


def plot_missions(summaries, p_f: float, output: str | Path, title: str = '') -> Path:
    """Draw the reward distribution per policy and each failure rate against ``P_f``."""
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    figure, (rewards, failures) = plt.subplots(1, 2, figsize=(11, 4.5), dpi=120)
    names = [summary.policy for summary in summaries]
    rewards.boxplot([[o.reward for o in summary.outcomes] for summary in summaries],
                    tick_labels=names, showmeans=True)
    rewards.set_ylabel('reward collected per mission')
    rates = np.array([summary.failure_rate for summary in summaries])
    low = rates - np.array([summary.failure_wilson_lo for summary in summaries])
    high = np.array([summary.failure_wilson_hi for summary in summaries]) - rates
    failures.bar(names, rates, yerr=[low, high], capsize=6, color='tab:blue', alpha=0.7,
                 label='mission failure (95% Wilson)')
    failures.axhline(p_f, color='tab:red', ls='--', label=f'P_f = {p_f:g}')
    failures.set_ylabel('share of missions that ran out of energy')
    failures.legend(fontsize=8)
    figure.suptitle(title, fontsize=10)
    figure.tight_layout()
    figure.savefig(output)
    plt.close(figure)
    return output
