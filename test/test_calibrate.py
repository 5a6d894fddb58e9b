"""``nco2-calibrate``: the energy model fitted from a bag whose robot has a known true rate."""

import json
import re

from geometry_msgs.msg import PoseStamped
import pytest

from nco2_ros.energy import EnergyModel
from nco2_ros.energy.legs import Leg, Stay
from nco2_ros.ros.qos import POSE_QOS
from nco2_ros.ros.tools.bags import BagMessage, write_bag, write_gauge_bag
from nco2_ros.ros.tools.calibrate import bag_legs, main

TRUE_RATE = 1.3  # Wh/m, against a configured 1.0
CAPACITY = 500.0  # Wh: the gauge publishes a percentage, quantized to 0.1 % of this
CONFIGURED = 1.0  # Wh/m: --energy-per-meter


def field_bag(path, sites=14, seed=0, stand_wh=0.0, rate=TRUE_RATE, capacity=CAPACITY):
    """Write a gauge bag of a robot spending ``rate`` Wh/m (``bags.write_gauge_bag``)."""
    return write_gauge_bag(path, sites, rate, capacity, seed, stand_wh)


def test_a_bag_with_a_known_rate_is_fitted_and_written_as_a_calibration_file(
        tmp_path, capsys):
    bag = field_bag(tmp_path / 'mission')
    out, plot = tmp_path / 'robot1.json', tmp_path / 'fit.png'
    code = main([str(bag), '--battery-capacity-wh', str(CAPACITY), '--gauge-noise', '0.3',
                 '--out', str(out), '--plot', str(plot), '--json'])
    assert code == 0
    fit = json.loads(capsys.readouterr().out)
    # One leg per arrival: 14 sites, fewer where a route passes within arrival_radius of a
    # later site (reached early); the drive home (no depot_pose here) ends no leg.
    assert 12 <= fit['legs'] <= 14
    low, high = fit['energy_per_meter_90_low'], fit['energy_per_meter_90_high']
    assert low <= TRUE_RATE <= high and high - low < 0.8
    assert fit['energy_per_meter_learned'] == pytest.approx(TRUE_RATE, rel=0.2)
    model = EnergyModel.load(out)  # what the node's calibration_file reads
    assert model.observations == fit['legs']
    assert model.rate_mean == pytest.approx(fit['energy_per_meter_learned'])
    assert plot.stat().st_size > 20_000


def test_readings_along_a_leg_count_once(tmp_path):
    from nco2_ros.ros.tools.bags import read_bag

    observed = bag_legs(read_bag(field_bag(tmp_path / 'mission', sites=3)), CAPACITY)
    legs = [leg for leg in observed if isinstance(leg, Leg)]
    stays = [stay for stay in observed if isinstance(stay, Stay)]
    assert len(legs) == 3  # about 100 readings, three arrivals
    # A stay per site, closed by the first reading 2 arrival radii on: travel, no visit.
    assert len(stays) == 3 and all(2.0 < stay.distance <= 2.5 for stay in stays)


def test_the_energy_a_robot_spends_standing_at_sites_is_learned_apart(tmp_path, capsys):
    bag = field_bag(tmp_path / 'mission', stand_wh=4.0)
    assert main([str(bag), '--battery-capacity-wh', str(CAPACITY), '--json']) == 0
    fit = json.loads(capsys.readouterr().out)
    # 14 stays of 4 Wh (the prior, 0, counts as one), less the travel of the ~2.4 m driven
    # in each at the learned rate; a route passing within arrival_radius of a later site
    # makes a stay of travel only.  The travel rate is not pushed up by the stays.
    assert 2.5 <= fit['site_energy_learned'] <= 4.5
    assert fit['site_observations'] >= 10  # 14 sites, some reached on the way to others
    assert fit['energy_per_meter_learned'] == pytest.approx(TRUE_RATE, rel=0.2)


def test_bags_that_say_nothing_are_one_line_errors(tmp_path, capsys):
    assert main([str(tmp_path / 'missing')]) == 2
    assert 'no such bag' in capsys.readouterr().err
    empty = write_bag(tmp_path / 'empty', [BagMessage('/robot_pose', 1, PoseStamped(),
                                                      POSE_QOS)])
    assert main([str(empty)]) == 2
    err = capsys.readouterr().err
    assert 'no complete leg' in err and err.count('\n') == 1
    assert main([str(empty), '--rate-cv', '0']) == 2
    assert 'rate_cv' in capsys.readouterr().err


@pytest.mark.parametrize('rate_cv', [0.3, 2.0])
@pytest.mark.parametrize('factor', [0.05, 0.3, 1.0, 3.0, 20.0])
def test_a_rate_far_from_the_configured_one_is_found_or_refused_naming_the_flag(
        tmp_path, capsys, factor, rate_cv):
    # Issue 36: a robot at 0.06x got 0.37 +- 0.12 (the prior's grid could not reach it).
    rate = factor * CONFIGURED
    capacity = CAPACITY * max(1.0, factor)  # a big spender, a big battery (same quantization)
    bag = field_bag(tmp_path / 'mission', rate=rate, capacity=capacity)
    flags = [str(bag), '--battery-capacity-wh', str(capacity), '--gauge-noise',
             str(0.3 * capacity / CAPACITY), '--rate-cv', str(rate_cv), '--json']
    code = main([*flags, '--energy-per-meter', str(CONFIGURED)])
    out, err = capsys.readouterr()
    if code == 2:  # said it cannot: one line, the flag and the value to rerun with
        assert factor != 1.0 and rate_cv == 0.3, err  # cv 2: 45x is within 3 prior sds
        assert err.count('\n') == 1 and 'beyond its prior' in err, err
        suggested = float(re.search(r'rerun with --energy-per-meter (\S+)', err).group(1))
        assert suggested == pytest.approx(rate, rel=0.25)
        code = main([*flags, '--energy-per-meter', str(suggested)])
        out, err = capsys.readouterr()
    assert code == 0, err
    fit = json.loads(out)
    assert fit['energy_per_meter_90_low'] <= rate <= fit['energy_per_meter_90_high'], fit
    assert fit['energy_per_meter_learned'] == pytest.approx(rate, rel=0.25)


def test_a_bag_whose_legs_spend_nothing_is_a_one_line_error(tmp_path, capsys):
    bag = field_bag(tmp_path / 'mission', sites=3, rate=0.0)
    assert main([str(bag), '--battery-capacity-wh', str(CAPACITY)]) == 2
    err = capsys.readouterr().err
    assert 'no rate to fit' in err and err.count('\n') == 1


def test_the_calibration_plot_says_wh_and_explains_its_marks(tmp_path, monkeypatch):
    from matplotlib.figure import Figure

    from nco2_ros.energy import EnergyPrior
    from nco2_ros.ros.tools.calibrate import plot_fit

    saved = []
    monkeypatch.setattr(Figure, 'savefig', lambda figure, *args, **kwargs: saved.append(figure))
    model = EnergyModel(EnergyPrior(CONFIGURED))
    legs = [Leg(distance, TRUE_RATE * distance) for distance in (3.0, 5.0, 8.0, 13.0)]
    for leg in legs:
        model.update(leg.distance, leg.energy)
    plot_fit(model, legs, tmp_path / 'fit.png')
    (figure,) = saved
    fit, probability = figure.axes
    assert fit.get_xlabel() == 'distance driven per leg [m]'
    assert fit.get_ylabel() == 'energy spent per leg [Wh]' and 'Wh/m' in fit.get_title()
    texts = [text.get_text() for text in fit.get_legend().get_texts()]
    assert texts[:2] == ['90 % predictive band (fitted model)', 'predictive median']
    assert 'configured rate (1 Wh/m)' in texts and 'legs of the bag' in texts
    assert probability.get_xlabel() and probability.get_ylabel() and probability.get_legend()
