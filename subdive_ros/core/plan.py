"""
A plan: a reference trajectory, how it was made, and its exchange as named numbers.

A trajectory is an ``ExponentialProfile`` or a ``min_time.RateLimitedProfile``; both
have the same interface: ``family``, ``duration_s``, ``model``, ``states(t)``, ``u(t)``,
``u_integral(t0, t1)``, ``max_abs_u``, ``min_depth_m``, ``to_fields()`` and the class
method ``from_fields(fields, model)``.
Times are seconds from the start of the maneuver.
"""

from dataclasses import dataclass

import numpy as np

from .exponential_profile import ExponentialProfile
from .min_time import FAMILY_CODE as MIN_TIME_FAMILY, RateLimitedProfile

FORMAT_VERSION = 1.0
METHODS = ('fitted', 'search', 'min-time')
"""How a plan was made: the fitted laws, the direct search, or the min-time planner."""
_FAMILIES = {1.0: ExponentialProfile, MIN_TIME_FAMILY: RateLimitedProfile}


def family_code(trajectory):
    """Return the number that names ``trajectory``'s class in a plan's fields."""
    for code, trajectory_class in _FAMILIES.items():
        if isinstance(trajectory, trajectory_class):
            return code
    raise ValueError(f'unregistered trajectory family {type(trajectory).__name__}')


@dataclass(frozen=True)
class Plan:
    """
    A reference maneuver ready to fly.

    ``method`` is one of ``METHODS``; ``note`` says why (e.g. that the search was used
    outside the fitted range); ``u_limit`` is the bound the plan was made to respect
    [m/s^3] (``u_max`` less any margin kept for feedback).
    """

    trajectory: object
    method: str
    u_limit: float
    note: str = ''

    def to_fields(self):
        """Return the plan as named floats (see the README's plan message table)."""
        fields = {'format_version': FORMAT_VERSION, 'family': family_code(self.trajectory),
                  'method': float(METHODS.index(self.method)), 'u_limit': self.u_limit,
                  'max_abs_u': self.trajectory.max_abs_u}
        fields.update(self.trajectory.to_fields())
        return fields


def plan_from_fields(fields, model):
    """
    Rebuild and check a plan received as named floats; raise ``ValueError`` if unusable.

    The trajectory is recomputed from its defining numbers, so what a controller flies
    is what it has checked: its exact ``max |u|`` must be within ``model.u_max`` and the
    plan's own ``u_limit``.
    """
    if fields.get('format_version') != FORMAT_VERSION:
        raise ValueError(f'plan format {fields.get("format_version")!r}, '
                         f'expected {FORMAT_VERSION}')
    values = np.array([v for k, v in fields.items() if k != 'start_u'], dtype=float)
    if not np.all(np.isfinite(values)):
        raise ValueError('plan has non-finite numbers')
    trajectory_class = _FAMILIES.get(fields.get('family'))
    if trajectory_class is None:
        raise ValueError(f'unknown trajectory family {fields.get("family")!r}')
    method_code = fields.get('method', -1.0)
    if method_code not in range(len(METHODS)):
        raise ValueError(f'unknown planning method code {method_code!r}')
    u_limit = fields.get('u_limit', np.nan)
    if not 0.0 < u_limit <= model.u_max:
        raise ValueError(f'plan limit {u_limit!r} is not within (0, u_max={model.u_max}]')
    trajectory = trajectory_class.from_fields(fields, model)
    if trajectory.max_abs_u > u_limit:
        raise ValueError(f'plan commands |u| up to {trajectory.max_abs_u:.6g}, '
                         f'beyond its limit {u_limit:.6g}')
    return Plan(trajectory, METHODS[int(method_code)], u_limit)


def held_command(trajectory, t0_s, period_s):
    """
    Return the command to hold over ``[t0_s, t0_s + period_s]`` for ``trajectory`` [m/s^3].

    The mean of ``u_ref`` over the period, exactly. Holding ``u_ref(t0)`` instead delays
    the command by half a period on average (the 100 m maneuver then ends about 0.1 m
    off at 10 Hz); the mean has no such bias, and it is never larger in magnitude than
    ``max |u_ref|``, so the limit holds for the held command too.
    """
    return trajectory.u_integral(t0_s, t0_s + period_s) / period_s
