"""
PNG figures of planned paths, of a map's routes and of mission outcomes.

Every figure labels its axes with their unit and explains each colour and
marker in a legend: visited sites (in the route's colour, numbered in visiting
order), unvisited sites (grey; a marker's area grows with the site's reward),
the start (a filled disc) and the goal (a larger ring, so that a start that is
also the goal shows inside it).  On maps, obstacles are drawn over the routes,
so that a route along a row end never hides the trees.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use('Agg')  # files only; never needs a display

from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402
import matplotlib.patheffects as patheffects  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from nco2_ros.core.problem import Problem  # noqa: E402

TSPLIB_UNIT = 'TSPLIB distance units'  # a TSPLIB file's coordinates carry no unit
UNVISITED = '0.65'  # grey
START, GOAL = 'red', 'green'
ROUTE = 'tab:blue'
# Drawing order, bottom up: the map, the route, obstacles over it, sites, their numbers, ends.
Z_MAP, Z_ROUTE, Z_OBSTACLES, Z_SITES, Z_ORDER, Z_GOAL, Z_START = 0, 2, 3, 4, 5, 6, 7


def _sizes(rewards: np.ndarray) -> np.ndarray:
    """Return marker areas growing with the rewards (8 for none, 48 for the largest)."""
    rewards = np.asarray(rewards, dtype=np.float64)
    return 8.0 + 40.0 * rewards / max(float(rewards.max(initial=0.0)), 1e-12)


def _label_axes(axes, unit: str) -> None:
    axes.set_xlabel(f'x [{unit}]')
    axes.set_ylabel(f'y [{unit}]')


def _mark_ends(axes, start: Sequence[float], goal: Sequence[float], start_colour: str = START,
               goal_colour: str = GOAL, labels: bool = True) -> None:
    """Draw the goal as a large ring and the start as a smaller disc (visible inside the ring)."""
    axes.scatter(*goal, s=260, facecolors='none', edgecolors=goal_colour, linewidths=2.2,
                 zorder=Z_GOAL, label='goal (ring)' if labels else None)
    axes.scatter(*start, s=70, color=start_colour, edgecolors='black', linewidths=0.8,
                 zorder=Z_START, label='start (disc)' if labels else None)


def _number_stops(axes, stops: np.ndarray, colour: str = 'black') -> None:
    """Write each stop's place in the visiting order (1, 2, ...) beside it."""
    outline = [patheffects.withStroke(linewidth=2.0, foreground='white')]
    for order, (x, y) in enumerate(stops, start=1):
        axes.annotate(str(order), (x, y), xytext=(3, 3), textcoords='offset points',
                      fontsize=6, color=colour, zorder=Z_ORDER, path_effects=outline)


def _legend(axes, extra: Sequence = ()) -> None:
    """Put the legend beside the axes, with ``extra`` handles after the drawn ones."""
    handles, labels = axes.get_legend_handles_labels()
    handles = list(handles) + list(extra)
    labels = list(labels) + [handle.get_label() for handle in extra]
    axes.legend(handles, labels, loc='upper left', fontsize=7, bbox_to_anchor=(1.01, 1.0))


def plot_path(problem: Problem, path: Sequence[int], output: str | Path, title: str = '',
              unit: str = TSPLIB_UNIT) -> Path:
    """Draw the sites (area ~ reward), the path in visiting order, start and goal to a PNG."""
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    figure, axes = plt.subplots(figsize=(8.6, 6), dpi=120)
    draw_path(axes, problem, path, title or problem.name, unit)
    _legend(axes)
    figure.tight_layout()
    figure.savefig(output, bbox_inches='tight')  # no margins beside the equal axes
    plt.close(figure)
    return output


def draw_path(axes, problem: Problem, path: Sequence[int], title: str,
              unit: str = TSPLIB_UNIT) -> None:
    """Draw one path on matplotlib ``axes`` (for figures with several panels), labelled."""
    if problem.coordinates is None:
        raise ValueError('plotting needs a problem with coordinates')
    xy = problem.coordinates
    sizes = _sizes(problem.rewards)
    nodes = np.asarray(path, dtype=int)
    stops = nodes[1:-1]
    unvisited = np.setdiff1d(np.arange(problem.num_vertices),
                             [*nodes, problem.start, problem.goal])
    axes.scatter(xy[unvisited, 0], xy[unvisited, 1], s=sizes[unvisited], c=UNVISITED,
                 zorder=Z_SITES, label='unvisited site (area ~ reward)')
    axes.plot(xy[nodes, 0], xy[nodes, 1], '-', color=ROUTE, lw=1.4, zorder=Z_ROUTE,
              label='path (numbers: visiting order)')
    axes.scatter(xy[stops, 0], xy[stops, 1], s=sizes[stops], c=ROUTE, zorder=Z_SITES,
                 label='visited site (area ~ reward)')
    _number_stops(axes, xy[stops])
    _mark_ends(axes, xy[problem.start], xy[problem.goal])
    _label_axes(axes, unit)
    axes.set_aspect('equal', adjustable='datalim')
    axes.set_title(title)


def plot_team(team, paths: Sequence[Sequence[int]], output: str | Path, title: str = '',
              unit: str = TSPLIB_UNIT) -> Path:
    """Draw a fleet's sites (area ~ reward), each robot's numbered path in its colour and ends."""
    first = team.robots[0]
    if first.coordinates is None:
        raise ValueError('plotting needs a problem with coordinates')
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    xy = first.coordinates
    rewards = np.max([robot.rewards for robot in team.robots], axis=0)
    sizes = _sizes(rewards)
    figure, axes = plt.subplots(figsize=(8.6, 6.5), dpi=120)
    visited = {v for path in paths for v in path}
    visited |= {v for robot in team.robots for v in (robot.start, robot.goal)}
    unvisited = np.array(sorted(set(range(first.num_vertices)) - visited), dtype=int)
    axes.scatter(xy[unvisited, 0], xy[unvisited, 1], s=sizes[unvisited], c=UNVISITED,
                 zorder=Z_SITES, label='unvisited site (area ~ reward)')
    colours = plt.get_cmap('tab10')
    for k, (name, robot, path) in enumerate(zip(team.names, team.robots, paths)):
        colour = colours(k % 10)
        nodes = np.asarray(path, dtype=int)
        stops = nodes[1:-1]
        reward = float(robot.rewards[nodes[1:]].sum())
        axes.plot(xy[nodes, 0], xy[nodes, 1], '-', color=colour, lw=1.4, zorder=Z_ROUTE,
                  label=f'{name}: {len(stops)} sites visited, R = {reward:.2f}')
        axes.scatter(xy[stops, 0], xy[stops, 1], s=sizes[stops], color=colour, zorder=Z_SITES)
        _number_stops(axes, xy[stops], colour)
        _mark_ends(axes, xy[robot.start], xy[robot.goal], colour, colour, labels=False)
    ends = [Line2D([], [], ls='', marker='o', markersize=8, markerfacecolor='white',
                   markeredgecolor='black', label='start (disc, robot\'s colour)'),
            Line2D([], [], ls='', marker='o', markersize=14, markerfacecolor='none',
                   markeredgecolor='black', markeredgewidth=2, label='goal (ring)'),
            Line2D([], [], ls='', marker='$1$', color='black',
                   label='visiting order (robot\'s colour)')]
    _label_axes(axes, unit)
    axes.set_aspect('equal', adjustable='datalim')
    axes.set_title(title or first.name, fontsize=9)
    _legend(axes, ends)
    figure.tight_layout()
    figure.savefig(output, bbox_inches='tight')  # no margins beside the equal axes
    plt.close(figure)
    return output


def draw_map(axes, grid, obstacles_over: bool = False) -> list[Patch]:
    """
    Draw a drivable grid: obstacles black, undrivable space grey, free space white.

    Return the legend's patches for them.  With ``obstacles_over``, the
    obstacles are drawn once more over what lies below ``Z_OBSTACLES``
    (routes): a route along an obstacle then never hides it.
    """
    occupancy_map = grid.map
    height, width = occupancy_map.shape
    shade = np.where(grid.free, 1.0, 0.75)
    occupied = occupancy_map.occupancy >= grid.settings.occupied_threshold
    shade[occupied] = 0.0
    x0, y0 = occupancy_map.origin
    size = occupancy_map.resolution
    extent = (x0, x0 + width * size, y0, y0 + height * size)
    axes.imshow(shade, origin='lower', extent=extent, cmap='gray', vmin=0.0, vmax=1.0,
                interpolation='nearest', zorder=Z_MAP)
    if obstacles_over:
        axes.imshow(np.ma.masked_where(~occupied, np.zeros(occupied.shape)), origin='lower',
                    extent=extent, cmap='gray', vmin=0.0, vmax=1.0, interpolation='nearest',
                    zorder=Z_OBSTACLES)
    return [Patch(facecolor='black', edgecolor='black', label='obstacle (occupied cell)'),
            Patch(facecolor='0.75', edgecolor='0.5',
                  label=f'not drivable (within robot radius {grid.settings.robot_radius:g} m'
                        + (')' if grid.settings.unknown_is_free else ', or unknown)'))]


def plot_route(instance, path: Sequence[int], output: str | Path, title: str = '') -> Path:
    """Draw the map, every point (area ~ reward), the drivable route and its numbered stops."""
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    found = instance.geodesics
    figure, axes = plt.subplots(figsize=(9, 7), dpi=120)
    patches = draw_map(axes, found.grid, obstacles_over=True)
    placed = np.array([j.position if j.position is not None else point
                       for j, point in zip(found.joints, instance.points)])
    problem = instance.problem
    rows = [instance.vertices[v] for v in path]  # the path as rows of the points
    sizes = np.full(len(placed), 12.0)
    sizes[instance.vertices] = _sizes(problem.rewards)
    ends = {instance.vertices[problem.start], instance.vertices[problem.goal]}
    unvisited = sorted(set(range(len(placed))) - set(rows) - ends - set(instance.unreachable))
    axes.scatter(placed[unvisited, 0], placed[unvisited, 1], s=sizes[unvisited], c=UNVISITED,
                 edgecolors='0.3', linewidths=0.4, zorder=Z_SITES,
                 label='unvisited site (area ~ reward)')
    if instance.unreachable:
        axes.scatter(placed[instance.unreachable, 0], placed[instance.unreachable, 1], s=40,
                     c='tab:red', marker='x', zorder=Z_SITES, label='unreachable site')
    route = instance.route(path)
    axes.plot(route[:, 0], route[:, 1], '-', color=ROUTE, lw=1.2, zorder=Z_ROUTE,
              label='drivable route (numbers: visiting order)')
    stops = placed[rows[1:-1]]
    axes.scatter(stops[:, 0], stops[:, 1], s=sizes[rows[1:-1]], c=ROUTE, edgecolors='white',
                 linewidths=0.4, zorder=Z_SITES, label='visited site (area ~ reward)')
    _number_stops(axes, stops)
    _mark_ends(axes, placed[instance.vertices[problem.start]],
               placed[instance.vertices[problem.goal]])
    _label_axes(axes, 'm, map frame')
    axes.set_aspect('equal')
    axes.set_title(title, fontsize=9)
    _legend(axes, patches)
    figure.tight_layout()
    figure.savefig(output, bbox_inches='tight')  # no margins beside the equal axes
    plt.close(figure)
    return output


def plot_missions(summaries, p_f: float, output: str | Path, title: str = '') -> Path:
    """Draw the reward distribution per policy and each failure rate against ``P_f``."""
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    figure, (rewards, failures) = plt.subplots(1, 2, figsize=(11, 4.8), dpi=120)
    names = [summary.policy for summary in summaries]
    drawn = rewards.boxplot([[o.reward for o in summary.outcomes] for summary in summaries],
                            tick_labels=names, showmeans=True)
    mean, median = drawn['means'][0], drawn['medians'][0]
    rewards.legend(handles=[
        Line2D([], [], ls='', marker=mean.get_marker(), color=mean.get_markerfacecolor(),
               markeredgecolor=mean.get_markeredgecolor(), label='mean'),
        Line2D([], [], color=median.get_color(), label='median'),
        Patch(facecolor='none', edgecolor='black', label='box: quartiles; whiskers: 1.5 IQR'),
        Line2D([], [], ls='', marker='o', markerfacecolor='none', color='black',
               label='outlier mission'),
    ], fontsize=7, loc='best')
    rewards.set_xlabel('policy')
    rewards.set_ylabel('reward collected per mission')
    rates = np.array([summary.failure_rate for summary in summaries])
    low = rates - np.array([summary.failure_wilson_lo for summary in summaries])
    high = np.array([summary.failure_wilson_hi for summary in summaries]) - rates
    failures.bar(names, rates, yerr=[low, high], capsize=6, color='tab:blue', alpha=0.7,
                 label='failure rate (error bar: 95% Wilson interval)')
    failures.axhline(p_f, color='tab:red', ls='--', label=f'P_f = {p_f:g}')
    failures.set_xlabel('policy')
    failures.set_ylabel('share of missions that ran out of energy')
    failures.legend(fontsize=8)
    figure.suptitle(title, fontsize=10)
    figure.tight_layout()
    figure.savefig(output)
    plt.close(figure)
    return output
