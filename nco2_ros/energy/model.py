"""
What travel really costs this robot: a posterior over its energy rate and cost dispersion.

The planner's cost model says a leg of length ``d`` costs
``r d (kappa + (1 - kappa) X)`` watt-hours, ``X ~ Exp(1)``: ``r`` the energy per
meter (``energy_per_meter``), ``kappa`` the deterministic share.  Both are guesses
from a spec sheet.  :class:`EnergyModel` holds a posterior over ``(kappa, r)`` on
a grid, starting from a prior built from the configured values, and updates it
leg by leg from what the robot really spent over what it really drove, with the
gauge's noise in the likelihood (a shifted exponential convolved with a normal:
SciPy's ``exponnorm``).

A leg is the unit of evidence: one leg's cost is one draw of ``X``, so several
readings along the same leg are not independent measurements of the rate (a
gauge at 50 Hz would otherwise make the posterior collapse after one leg).

Planning uses the posterior predictive (:meth:`EnergyModel.cost_model`): a
:class:`nco2_ros.core.costs.MixtureCost` whose components are Gauss-Hermite nodes of
the posterior of ``log r`` (each with the posterior mean of ``kappa`` at that
rate), so the rate is common to all edges of a path: an uncertain rate makes
long plans riskier, as it should, and the exact failure integrates over it.
Budgets stay in meters at the configured rate (energy / ``energy_per_meter``);
the components scale costs by ``r / energy_per_meter``.

Shapes: K kappa grid points, R rate grid points.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
import json
import math
import os
from pathlib import Path
import tempfile

import numpy as np
import scipy.special
import scipy.stats

from nco2_ros.core.costs import MixtureCost

RATE_POINTS = 241
KAPPA_POINTS = 20
KAPPA_MAX = 0.95  # the grid's largest kappa: a cost with no randomness left is no model
GAUSS_HERMITE_NODES = 8  # rate components of the predictive cost model
FORMAT = 'nco2_ros energy model'
# The defaults of the node and the simulator (docs/missions.md, *The information limit, and the
# default prior*: why).
DEFAULT_RATE_CV = 0.07
DEFAULT_KAPPA_SD = 0.15
VERSION = 1


@dataclass(frozen=True)
class EnergyPrior:
    """What the configuration says, and how far to trust it."""

    energy_per_meter: float  # configured rate r0 (Wh/m, or the unit of the energy inputs)
    rate_cv: float = DEFAULT_RATE_CV  # coefficient of variation of the rate prior (lognormal)
    kappa: float = 0.5  # configured deterministic share
    kappa_sd: float = DEFAULT_KAPPA_SD  # sd of the kappa prior; 0: kappa is known
    gauge_sd: float = 0.0  # sd of one energy reading's error (the inputs' unit)
    # Energy a visit to a site spends besides travel (sampling, waiting; the inputs'
    # unit): the prior's mean, worth one stay (the first stay moves it halfway).
    site_energy: float = 0.0

    def __post_init__(self) -> None:
        checks = {
            'energy_per_meter': self.energy_per_meter > 0.0,
            'rate_cv': 0.0 < self.rate_cv <= 2.0,
            'kappa': 0.0 <= self.kappa < 1.0,
            'kappa_sd': 0.0 <= self.kappa_sd <= 1.0,
            'gauge_sd': self.gauge_sd >= 0.0,
            'site_energy': self.site_energy >= 0.0,
        }
        for name, ok in checks.items():
            value = getattr(self, name)
            if not (math.isfinite(value) and ok):
                raise ValueError(f'energy prior: {name} out of range, got {value!r}')


class EnergyModel:
    """
    Posterior over ``(kappa, rate)`` on a grid; ``update`` per leg, ``cost_model`` to plan.

    The state is public and plain: ``kappas`` (K,), ``rates`` (R,), ``log_posterior``
    (K, R, normalized so that it sums to 1 in probability), ``observations``.
    """

    def __init__(self, prior: EnergyPrior, centre: float | None = None) -> None:
        """
        Start from ``prior`` on a rate grid around ``centre`` (default: the configured rate).

        A calibration (``nco2-calibrate``) centres the grid on what its legs spend,
        so that a rate far from the configured one is on the grid; the prior stays
        the configured one.
        """
        self.prior = prior
        centre = prior.energy_per_meter if centre is None else centre
        if not (math.isfinite(centre) and centre > 0.0):
            raise ValueError(f'energy model: the rate grid\'s centre must be > 0, got {centre!r}')
        log_sd = math.sqrt(math.log1p(prior.rate_cv ** 2))
        # Wide enough for a configuration off by 3x whatever the prior says.
        reach = max(6.0 * log_sd, math.log(3.0))
        self.rates = centre * np.exp(np.linspace(-reach, reach, RATE_POINTS))
        log_rate_prior = scipy.stats.norm.logpdf(
            np.log(self.rates), math.log(prior.energy_per_meter) - 0.5 * log_sd ** 2, log_sd)
        if prior.kappa_sd == 0.0:
            self.kappas = np.array([prior.kappa])
            log_kappa_prior = np.zeros(1)
        else:
            self.kappas = np.linspace(0.0, KAPPA_MAX, KAPPA_POINTS)
            log_kappa_prior = scipy.stats.norm.logpdf(self.kappas, prior.kappa, prior.kappa_sd)
        # shape: (K, R)
        self.log_posterior = _normalized(log_kappa_prior[:, None] + log_rate_prior[None, :])
        self.observations = 0
        # Stays at sites (energy spent standing): count, mean and sum of squared deviations.
        self.stays, self.stay_mean, self.stay_m2 = 0, 0.0, 0.0

    # Filter-style API.

    def update(self, distance: float, energy: float, noise_sd: float | None = None) -> None:
        """
        Learn from one leg: ``energy`` spent over ``distance`` driven.

        ``noise_sd`` is the sd of the energy difference's error (default: two
        readings of the prior's ``gauge_sd``).  Legs shorter than a millimeter
        carry no information and are skipped.
        """
        if not (math.isfinite(distance) and math.isfinite(energy)) or distance < 0.0:
            raise ValueError(f'a leg needs a finite distance >= 0 and a finite energy, got '
                             f'{distance!r}, {energy!r}')
        if distance < 1e-3:
            return
        if noise_sd is None:
            noise_sd = math.sqrt(2.0) * self.prior.gauge_sd
        # At least a grid step of noise: the shift is a hard edge (no rate above energy /
        # (kappa distance) is possible), and a grid point beyond it would take the mass
        # of the cell below with it (the posterior missed the truth 2x too often).
        # The grid's centre: the configured rate, or where a calibration centred it.
        step = math.log(self.rates[1] / self.rates[0])
        centre = math.sqrt(self.rates[0] * self.rates[-1])
        noise_sd = max(noise_sd, step * centre * distance)
        if energy < -4.0 * noise_sd:
            raise ValueError(f'the energy rose by {-energy:g} over a leg of {distance:g} m, more '
                             'than the gauge noise explains: a recharge or a gauge jump, not a '
                             'cost')
        shift = distance * self.kappas[:, None] * self.rates[None, :]  # shape: (K, R)
        scale = distance * (1.0 - self.kappas[:, None]) * self.rates[None, :]
        log_likelihood = scipy.stats.exponnorm.logpdf(energy, scale / noise_sd, loc=shift,
                                                      scale=noise_sd)
        updated = self.log_posterior + np.nan_to_num(log_likelihood, nan=-np.inf)
        if not np.isfinite(updated.max()):
            raise ValueError(f'a leg of {distance:g} m costing {energy:g} is impossible under '
                             'every rate of the model (negative energy?)')
        self.log_posterior = _normalized(updated)
        self.observations += 1

    def update_stay(self, energy: float, distance: float = 0.0) -> None:
        """
        Learn from one stay at a site: ``energy`` spent from arriving to a reading after leaving.

        The travel of the ``distance`` driven before that reading is taken out at the
        learned rate.
        """
        if not (math.isfinite(energy) and math.isfinite(distance)) or distance < 0.0:
            raise ValueError(f'a stay needs a finite energy and distance >= 0, got {energy!r}, '
                             f'{distance!r}')
        energy -= self.rate_mean * distance
        self.stays += 1
        delta = energy - self.stay_mean
        self.stay_mean += delta / self.stays
        self.stay_m2 += delta * (energy - self.stay_mean)

    @property
    def site_energy_mean(self) -> float:
        """Posterior mean energy of a visit: the prior counts as one stay (never below 0)."""
        prior = self.prior.site_energy
        return max((prior + self.stays * self.stay_mean) / (1 + self.stays), 0.0)

    @property
    def site_energy_sd(self) -> float:
        """Posterior sd of the mean energy of a visit (normal-inverse-gamma, one prior stay)."""
        n = self.stays
        # Prior scale: two readings' noise (an energy difference), a stay's own spread
        # comes from the data.
        beta = (2.0 * self.prior.gauge_sd ** 2 + self.stay_m2
                + n * (self.stay_mean - self.prior.site_energy) ** 2 / (1 + n)) / 2.0
        return math.sqrt(beta / ((1.0 + n / 2.0) * (1 + n)))

    def predict(self, distance: float) -> tuple[float, float]:
        """Return the predictive mean and sd of the energy a leg of ``distance`` costs."""
        weights = np.exp(self.log_posterior)
        kappa = self.kappas[:, None]
        mean = distance * self.rates[None, :]  # shape: (K, R)
        variance = (distance * (1.0 - kappa) * self.rates[None, :]) ** 2
        total = float((weights * mean).sum())
        spread = float((weights * (variance + mean ** 2)).sum()) - total ** 2
        return total, math.sqrt(max(spread, 0.0))

    def draw(self, distance: float, count: int, rng: np.random.Generator) -> np.ndarray:
        """Draw the energy of ``count`` legs of ``distance`` from the posterior predictive."""
        kappa, rate = self.draw_parameters(count, rng)
        return rate * distance * (kappa + (1.0 - kappa) * rng.exponential(size=count))

    def draw_parameters(self, count: int,
                        rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Draw ``count`` robots ``(kappa, rate)`` from the posterior (the prior before a leg)."""
        weights = np.exp(self.log_posterior).ravel()
        cell = rng.choice(weights.size, count, p=weights / weights.sum())
        return self.kappas[cell // self.rates.size], self.rates[cell % self.rates.size]

    # Summaries.

    @property
    def rate_mean(self) -> float:
        return float((np.exp(self.log_posterior).sum(0) * self.rates).sum())

    @property
    def rate_sd(self) -> float:
        marginal = np.exp(self.log_posterior).sum(0)
        return math.sqrt(max(float((marginal * self.rates ** 2).sum()) - self.rate_mean ** 2,
                             0.0))

    @property
    def kappa_mean(self) -> float:
        return float((np.exp(self.log_posterior).sum(1) * self.kappas).sum())

    def rate_interval(self, level: float = 0.9) -> tuple[float, float]:
        """Return the central credible interval of the rate."""
        cumulative = np.cumsum(np.exp(self.log_posterior).sum(0))
        low, high = (1.0 - level) / 2.0, (1.0 + level) / 2.0
        log_rates = np.log(self.rates)
        return (float(np.exp(np.interp(low, cumulative, log_rates))),
                float(np.exp(np.interp(high, cumulative, log_rates))))

    def outside_prior(self, sigmas: float = 3.0) -> bool:
        """Whether the learned rate lies more than ``sigmas`` prior sds from the configured."""
        prior = self.prior
        log_sd = math.sqrt(math.log1p(prior.rate_cv ** 2))
        return abs(math.log(self.rate_mean / prior.energy_per_meter)) > sigmas * log_sd

    def summary(self) -> dict[str, float]:
        """Return what a status or a log line reports."""
        low, high = self.rate_interval()
        return {'energy_per_meter_learned': self.rate_mean, 'energy_per_meter_sd': self.rate_sd,
                'energy_per_meter_90_low': low, 'energy_per_meter_90_high': high,
                'kappa_learned': self.kappa_mean, 'energy_observations': self.observations,
                'site_energy_learned': self.site_energy_mean,
                'site_energy_sd': self.site_energy_sd, 'site_observations': self.stays}

    # Planning.

    def cost_model(self, reference_rate: float | None = None,
                   nodes: int = GAUSS_HERMITE_NODES) -> MixtureCost:
        """
        Return the posterior predictive edge-cost model, in meters at ``reference_rate``.

        Budgets are energy / ``reference_rate`` (default: the prior's configured
        rate).  Component i scales a shifted-exponential cost by ``r_i /
        reference_rate`` and has the posterior mean kappa at ``r_i``; ``r_i`` and the
        weights are the Gauss-Hermite rule of a normal fitted to the posterior of
        ``log r``.
        """
        reference = self.prior.energy_per_meter if reference_rate is None else reference_rate
        weights = np.exp(self.log_posterior)  # shape: (K, R)
        log_rates = np.log(self.rates)
        marginal = weights.sum(0)  # shape: (R,)
        mean = float((marginal * log_rates).sum())
        sd = math.sqrt(max(float((marginal * log_rates ** 2).sum()) - mean ** 2, 0.0))
        points, point_weights = scipy.special.roots_hermitenorm(nodes)
        node_rates = np.exp(mean + sd * points)
        # The posterior mean of kappa given the rate, read off the grid at each node; in
        # logs, since far in the tails a rate's column underflows.
        column = np.exp(self.log_posterior - self.log_posterior.max(0))  # shape: (K, R)
        conditional = (column * self.kappas[:, None]).sum(0) / column.sum(0)
        node_kappas = np.interp(np.log(node_rates), log_rates, conditional)
        scales = node_rates / reference
        return MixtureCost(tuple(float(k) for k in np.clip(node_kappas, 0.0, KAPPA_MAX)),
                           tuple(float(s) for s in scales),
                           tuple(float(w) for w in point_weights / point_weights.sum()))

    # Persistence.

    def to_dict(self) -> dict[str, object]:
        return {'format': FORMAT, 'version': VERSION, 'prior': asdict(self.prior),
                'observations': self.observations, 'kappas': self.kappas.tolist(),
                'rates': self.rates.tolist(), 'log_posterior': self.log_posterior.tolist(),
                'stays': [self.stays, self.stay_mean, self.stay_m2]}

    @classmethod
    def from_dict(cls, values: dict) -> EnergyModel:
        """Rebuild a model written by :meth:`to_dict` (ValueError says what is wrong)."""
        if not isinstance(values, dict) or values.get('format') != FORMAT:
            raise ValueError(f'not an energy model (no "format": "{FORMAT}")')
        if values.get('version') != VERSION:
            raise ValueError(f'energy model version {values.get("version")!r}, this reads '
                             f'{VERSION}')
        try:
            model = cls(EnergyPrior(**values['prior']))
            kappas = np.asarray(values['kappas'], dtype=np.float64)
            rates = np.asarray(values['rates'], dtype=np.float64)
            log_posterior = np.asarray(values['log_posterior'], dtype=np.float64)
            observations = int(values['observations'])
            stays, stay_mean, stay_m2 = values.get('stays', (0, 0.0, 0.0))  # older files
            stays, stay_mean, stay_m2 = int(stays), float(stay_mean), float(stay_m2)
        except (KeyError, TypeError, ValueError) as error:
            raise ValueError(f'energy model: {error}') from None
        shape = (kappas.size, rates.size)
        if (kappas.ndim != 1 or rates.ndim != 1 or log_posterior.shape != shape
                or observations < 0 or not np.all(np.isfinite(rates))
                or not np.all(rates > 0.0) or np.isnan(log_posterior).any()
                or not np.isfinite(log_posterior.max()) or stays < 0
                or not (math.isfinite(stay_mean) and math.isfinite(stay_m2) and stay_m2 >= 0)):
            raise ValueError('energy model: the grid, the posterior or the stays are malformed')
        model.kappas, model.rates = kappas, rates
        model.log_posterior = _normalized(log_posterior)
        model.observations = observations
        model.stays, model.stay_mean, model.stay_m2 = stays, stay_mean, stay_m2
        return model

    def save(self, path: str | Path) -> Path:
        """Write the model as JSON atomically (a crash mid-write leaves the old file)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f'.{path.name}.')
        try:
            with os.fdopen(handle, 'w') as stream:
                json.dump(self.to_dict(), stream)
            os.replace(temporary, path)
        except BaseException:
            Path(temporary).unlink(missing_ok=True)
            raise
        return path

    @classmethod
    def load(cls, path: str | Path) -> EnergyModel:
        """Read a model written by :meth:`save` (OSError, or ValueError if corrupt)."""
        try:
            values = json.loads(Path(path).read_text())
        except json.JSONDecodeError as error:
            raise ValueError(f'{path}: not JSON: {error}') from None
        try:
            return cls.from_dict(values)
        except ValueError as error:
            raise ValueError(f'{path}: {error}') from None


def _normalized(log_weights: np.ndarray) -> np.ndarray:
    """Shift log weights so that their probabilities sum to 1."""
    return log_weights - scipy.special.logsumexp(log_weights)
