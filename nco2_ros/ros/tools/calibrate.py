"""
``nco2-calibrate BAG``: fit the robot's energy model from a recorded rosbag2 bag.

The bag's energy readings (``battery_status``, ``budget_samples`` or
``remaining_energy``), poses (``robot_pose`` or an ``odom`` Odometry topic),
sample sites and depot are replayed in time order through the node's own
pieces: the site table marks arrivals, :class:`nco2_ros.energy.legs.LegLog`
cuts the readings into one observation per leg, and
:class:`nco2_ros.energy.EnergyModel` learns from them.  Prints the fit with its
uncertainty, writes the calibration file the node reads (``calibration_file``),
and plots energy against distance with the predictive band and a probability
plot of the legs under the fitted model.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
import sys
from typing import Iterable, Sequence, TYPE_CHECKING

from nco2_ros.cli.args import OneLineParser

if TYPE_CHECKING:  # ROS, the bag reader and the energy model (scipy) after the arguments
    from nco2_ros.energy import EnergyModel, EnergyPrior
    from nco2_ros.energy.legs import Leg, Stay
    from nco2_ros.ros.tools.bags import BagMessage

PROG = 'nco2-calibrate'
ENERGY_TOPICS = ('battery_status', 'budget_samples', 'remaining_energy')


def _parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog=PROG, description=(
        'Fit the energy per meter and kappa of a robot from a rosbag2 bag of its energy '
        'readings and poses; write the planner\'s calibration file.'))
    parser.add_argument('bag', type=Path, help='rosbag2 folder (mcap or sqlite3)')
    parser.add_argument('--energy-per-meter', type=float, default=1.0,
                        help='the configured rate: the prior\'s centre (Wh/m)')
    parser.add_argument('--kappa', type=float, default=0.5, help='the configured kappa')
    parser.add_argument('--rate-cv', type=float, default=0.3,
                        help='coefficient of variation of the rate prior (wide: let the bag '
                             'speak)')
    parser.add_argument('--kappa-sd', type=float, default=0.15,
                        help='sd of the kappa prior (0: kappa known)')
    parser.add_argument('--gauge-noise', type=float, default=0.0,
                        help='sd of one energy reading\'s error (Wh)')
    parser.add_argument('--battery-capacity-wh', type=float, default=0.0,
                        help='battery_status with only a percentage: the full energy (Wh)')
    parser.add_argument('--arrival-radius', type=float, default=1.0,
                        help='a site or the depot this close counts as reached (m)')
    parser.add_argument('--out', type=Path, help='calibration file to write (JSON)')
    parser.add_argument('--plot', type=Path, help='PNG: energy vs distance, probability plot')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    return parser


def bag_legs(messages: Iterable[BagMessage], capacity_wh: float = 0.0,
             arrival_radius: float = 1.0, rise_tolerance: float = 0.0) -> list[Leg | Stay]:
    """Replay a bag's messages as the node reads them; return the legs and stays closed."""
    from nco2_ros.energy.legs import LegLog
    from nco2_ros.ros.inputs import SiteTable

    sites, log = SiteTable(), LegLog(rise_tolerance, 2.0 * arrival_radius)
    legs: list[Leg | Stay] = []
    here = depot = None
    for item in messages:
        name, message = item.topic.rsplit('/', 1)[-1], item.message
        if name == 'sample_sites':
            sites.apply(message.markers)
        elif name == 'depot_pose':
            depot = (message.pose.position.x, message.pose.position.y)
        elif name in ('robot_pose', 'odom'):
            pose = message.pose.pose if name == 'odom' else message.pose
            point = (pose.position.x, pose.position.y, pose.position.z)
            if not all(math.isfinite(v) for v in point):
                continue
            if here is not None:
                log.drove(math.dist(here[:2], point[:2]))
            here = point
            reached = sites.mark_visited(point, arrival_radius)
            if reached or (depot is not None and math.dist(point[:2], depot) <= arrival_radius):
                log.arrive(site=bool(reached))
        elif name in ENERGY_TOPICS:
            energy = _reading(name, message, capacity_wh)
            if energy is not None and (leg := log.read(energy)) is not None:
                legs.append(leg)
    return legs


def _reading(name: str, message, capacity_wh: float) -> float | None:
    """Return a message's energy as the node reads it, or None where the node refuses it."""
    from nco2_ros.ros.inputs import battery_energy, energy_samples, InputError

    try:
        if name == 'battery_status':
            return battery_energy(message, capacity_wh)
        values = [message.data] if name == 'remaining_energy' else message.data
        return float(energy_samples(values, name).mean())
    except InputError:
        return None


def fit(prior: EnergyPrior, observed: Sequence[Leg | Stay],
        sigmas: float = 3.0) -> tuple[EnergyModel, int, float]:
    """
    Fit the energy model to a bag's legs and stays; return it, the legs skipped, the legs' rate.

    The prior's grid spans a few prior sds around the configured rate: a rate far
    off would sit at its edge, fitted confidently wrong.  So the grid is centred
    on what the legs spend (their energy over their distance, the rate's
    unbiased estimate whatever kappa), with the prior still the configured one;
    where that rate lies more than ``sigmas`` prior sds from the configured (or
    the fit does: ``outside_prior``, the node's warning), the prior and the bag
    disagree and the fit would be the prior's compromise, not the robot's rate:
    ValueError, in one line naming the flag to change.
    """
    from nco2_ros.energy import EnergyModel
    from nco2_ros.energy.legs import Leg, Stay

    legs = [leg for leg in observed if isinstance(leg, Leg)]
    # A recharge or a gauge jump is no cost (EnergyModel.update skips it too).
    rise = 4.0 * math.sqrt(2.0) * prior.gauge_sd
    costs = [leg for leg in legs if leg.distance >= 1e-3 and leg.energy >= -rise]
    distance = sum(leg.distance for leg in costs)
    energy = sum(leg.energy for leg in costs)
    if not distance > 0.0:
        raise ValueError(f'none of the bag\'s {len(legs)} legs drove 1 mm or more: no rate '
                         'to fit')
    if not energy > 0.0:
        raise ValueError(f'the bag\'s {len(costs)} legs spent {energy:.4g} over {distance:.1f} m: '
                         'no rate to fit (check the energy topic and --battery-capacity-wh)')
    rate = energy / distance
    model = EnergyModel(prior, centre=rate)
    skipped = 0
    for leg in legs:
        try:
            model.update(leg.distance, leg.energy)
        except ValueError:
            skipped += 1  # a recharge or a gauge jump: not a cost
    for stay in observed:
        if isinstance(stay, Stay):
            model.update_stay(stay.energy, stay.distance)
    log_sd = math.sqrt(math.log1p(prior.rate_cv ** 2))
    configured = prior.energy_per_meter
    if abs(math.log(rate / configured)) > sigmas * log_sd or model.outside_prior(sigmas):
        raise ValueError(f'the bag\'s {len(costs)} legs spend {rate:.4g} per m ({energy:.4g} over '
                         f'{distance:.1f} m), {rate / configured:.3g}x --energy-per-meter '
                         f'{configured:g}, beyond its prior (--rate-cv {prior.rate_cv:g}): rerun '
                         f'with --energy-per-meter {rate:.3g} (or a wider --rate-cv)')
    return model, skipped, rate


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    # After the arguments: ROS, the bag reader and the energy model (scipy, numba; no torch).
    from nco2_ros.energy import EnergyPrior
    from nco2_ros.energy.legs import Leg
    from nco2_ros.ros.tools.bags import read_bag

    try:
        prior = EnergyPrior(args.energy_per_meter, args.rate_cv, args.kappa, args.kappa_sd,
                            args.gauge_noise)
        if not args.bag.exists():
            raise ValueError(f'{args.bag}: no such bag')
        messages = read_bag(args.bag)
        observed = bag_legs(messages, args.battery_capacity_wh, args.arrival_radius,
                            4.0 * math.sqrt(2.0) * args.gauge_noise)
        legs = [leg for leg in observed if isinstance(leg, Leg)]
        if not legs:
            raise ValueError(f'{args.bag}: no complete leg (energy readings before and after '
                             'an arrival at a site or the depot, and poses in between)')
        model, skipped, legs_rate = fit(prior, observed)
    except (OSError, ValueError) as error:
        print(f'{PROG}: error: {error}', file=sys.stderr)
        return 2
    summary = {'bag': str(args.bag), 'legs': len(legs) - skipped, 'legs_skipped': skipped,
               'distance_m': float(sum(leg.distance for leg in legs)),
               'energy': float(sum(leg.energy for leg in legs)),
               'energy_per_meter_of_legs': legs_rate, **model.summary()}
    if args.out is not None:
        summary['calibration_file'] = str(model.save(args.out))
    if args.plot is not None:
        summary['plot'] = str(plot_fit(model, legs, args.plot))
    if args.json:
        print(json.dumps(summary))
    else:
        print(f'{summary["legs"]} legs, {summary["distance_m"]:.1f} m, {summary["energy"]:.2f} '
              f'spent: energy per meter {model.rate_mean:.4g} +- {model.rate_sd:.2g} (90 % '
              f'{summary["energy_per_meter_90_low"]:.4g} .. '
              f'{summary["energy_per_meter_90_high"]:.4g}; configured '
              f'{args.energy_per_meter:g}), kappa {model.kappa_mean:.3g}; per site '
              f'{model.site_energy_mean:.4g} +- {model.site_energy_sd:.2g} '
              f'({model.stays} stays)')
        for key in ('calibration_file', 'plot'):
            if key in summary:
                print(f'{key}: {summary[key]}')
    return 0


def plot_fit(model: EnergyModel, legs: Sequence[Leg], output: Path) -> Path:
    """Plot energy vs distance with the 90 % predictive band, and the legs' probability plot."""
    import numpy as np

    from nco2_ros.cli.plotting import plt  # matplotlib only when asked for

    rng = np.random.default_rng(0)
    distances = np.array([leg.distance for leg in legs])
    energies = np.array([leg.energy for leg in legs])
    grid = np.linspace(0.0, max(distances.max(), 1e-3) * 1.1, 40)
    bands = np.array([np.percentile(model.draw(d, 4000, rng), [5, 50, 95])
                      if d > 0 else np.zeros(3) for d in grid])
    # Where each leg falls in its own predictive: uniform if the model fits.
    levels = np.sort([np.mean(model.draw(d, 4000, rng) <= e)
                      for d, e in zip(distances, energies)])
    figure, (left, right) = plt.subplots(1, 2, figsize=(11, 4.5))
    left.fill_between(grid, bands[:, 0], bands[:, 2], alpha=0.25,
                      label='90 % predictive band (fitted model)')
    left.plot(grid, bands[:, 1], label='predictive median')
    left.plot(grid, grid * model.prior.energy_per_meter, '--',
              label=f'configured rate ({model.prior.energy_per_meter:g} Wh/m)')
    left.scatter(distances, energies, s=14, color='k', label='legs of the bag')
    left.set_xlabel('distance driven per leg [m]')
    left.set_ylabel('energy spent per leg [Wh]')
    left.set_title(f'{model.rate_mean:.3g} +- {model.rate_sd:.2g} Wh/m, kappa '
                   f'{model.kappa_mean:.2f} ({model.observations} legs)')
    left.legend(fontsize=8)
    uniform = (np.arange(levels.size) + 0.5) / max(levels.size, 1)
    right.plot([0, 1], [0, 1], '--', color='grey', label='perfect fit')
    right.scatter(uniform, levels, s=14, color='k', label='legs, sorted')
    right.set_xlabel('uniform quantile')
    right.set_ylabel('predictive probability of each leg\'s energy')
    right.set_title('probability plot (fitted on the same legs)')
    right.legend(fontsize=8, loc='upper left')
    figure.tight_layout()
    output.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(output, dpi=110)
    plt.close(figure)
    return output


if __name__ == '__main__':
    sys.exit(main())
