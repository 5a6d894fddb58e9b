"""
The robot's energy: what travel really costs it, learned from what it spends.

``nco2_ros.energy.model``: the posterior of the energy per meter and the cost
dispersion, and the predictive cost model plans use.
"""

from nco2_ros.energy.model import DEFAULT_KAPPA_SD, DEFAULT_RATE_CV, EnergyModel, EnergyPrior

__all__ = ['DEFAULT_KAPPA_SD', 'DEFAULT_RATE_CV', 'EnergyModel', 'EnergyPrior']
