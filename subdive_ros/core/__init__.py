"""
The numerical core: the depth model, reference profiles, the searches and the planners.

Pure functions and small classes over numpy and scipy, units in names or docstrings.
Imports nothing of the other layers, and neither rclpy nor matplotlib.
"""

from .. import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(__name__, {
    'disturbances': ('WaterConditions', 'WaterPlant'),
    'exponential_profile': ('ExponentialProfile',),
    'fitted_laws': ('fit_laws', 'FittedLaws', 'load_laws', 'plan_with_laws', 'save_laws'),
    'min_time': ('BangBangBound', 'plan_min_time', 'RateLimitedProfile',
                 'time_optimal_bound'),
    'model': ('DEEPEST_OCEAN_M', 'DepthModel'),
    'plan': ('held_command', 'METHODS', 'Plan', 'plan_from_fields'),
    'planner': ('plan_maneuver', 'plan_to_rest', 'plan_to_surface', 'Replan', 'replan'),
    'search': ('ManeuverRequest', 'NoAdmissibleProfile', 'search_exponential'),
    'stops': ('plan_stop', 'stop_bound'),
})
