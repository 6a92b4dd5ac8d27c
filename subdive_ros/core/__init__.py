"""
The numerical core: the depth model, reference profiles, the searches and the planners.

Pure functions and small classes over numpy and scipy, units in names or docstrings.
Imports nothing of the other layers, and neither rclpy nor matplotlib.
"""

from .disturbances import WaterConditions, WaterPlant
from .exponential_profile import ExponentialProfile
from .fitted_laws import fit_laws, FittedLaws, load_laws, plan_with_laws, save_laws
from .min_time import (BangBangBound, plan_min_time, plan_stop, RateLimitedProfile,
                       time_optimal_bound)
from .model import DEEPEST_OCEAN_M, DepthModel
from .plan import held_command, METHODS, Plan, plan_from_fields
from .planner import plan_maneuver, plan_to_rest, plan_to_surface, Replan, replan
from .search import ManeuverRequest, NoAdmissibleProfile, search_exponential

__all__ = [
    'BangBangBound', 'DEEPEST_OCEAN_M', 'DepthModel', 'ExponentialProfile', 'FittedLaws',
    'ManeuverRequest', 'METHODS', 'NoAdmissibleProfile', 'Plan', 'RateLimitedProfile',
    'Replan', 'WaterConditions', 'WaterPlant', 'fit_laws', 'held_command', 'load_laws',
    'plan_from_fields', 'plan_maneuver', 'plan_min_time', 'plan_stop', 'plan_to_rest',
    'plan_to_surface', 'plan_with_laws', 'replan',
    'save_laws', 'search_exponential', 'time_optimal_bound']
