"""
The grid of switch states on which min-time replans are held to the bang-bang bound.

A replan starts wherever a maneuver happens to be (moving, accelerating, with a command in
force), so "within 5 % of the bound" must hold over such states, not only from rest. The
grid is the reference state and command of three maneuvers at nine switch times each
(10 % ... 90 % of the way):

- ``exp300``: the 300 m surfacing plan of the exponential family, retargeted to 150 m
  and 400 m, or stopped where it is (target = its depth);
- ``mt300``: the same maneuver planned by min-time: its holds put ``u0`` at ``-u_max``;
- ``dive``: a min-time dive from 20 m to 600 m, retargeted to 300 m and 900 m, or stopped;
- ``u0``: moving starts with ``u0 = +-u_max`` against and along the move.

Each case is held to ``rate_limited_optimum``, a yardstick independent of the planner.
"""

import time

import numpy as np

from ..core.min_time import DEFAULT_RATE_LIMIT_PER_S, plan_min_time, time_optimal_bound
from ..core.model import DepthModel
from ..core.ramps import transitions
from ..core.search import ManeuverRequest, NoAdmissibleProfile, search_exponential

SWITCH_FRACTIONS = tuple(np.round(np.arange(0.1, 0.95, 0.1), 2))
"""Switch times along each maneuver, as shares of its duration."""
GOAL_RATIO = 1.05
"""The goal: min-time t_f <= this x the bang-bang bound from the same state."""


def _retargets(name, trajectory, targets_m):
    """Yield ``(label, request)`` for switches along ``trajectory`` to each target or stop."""
    for fraction in SWITCH_FRACTIONS:
        depth, velocity, acceleration = (float(x) for x in
                                         trajectory.states(fraction * trajectory.duration_s))
        u0 = float(np.clip(trajectory.u(fraction * trajectory.duration_s),
                           -trajectory.model.u_max, trajectory.model.u_max))
        for target in targets_m:
            goal = depth if target == 'stop' else float(target)
            where = 'stop' if target == 'stop' else f'{goal:g} m'
            label = f'{name} {fraction:.1f} -> {where}'
            yield label, ManeuverRequest(depth, goal, velocity, acceleration, u0,
                                         trajectory.model)


def switch_grid(model=DepthModel()):
    """Return the grid as a list of ``(label, ManeuverRequest)`` (see the module docstring)."""
    surfacing = ManeuverRequest(300.0, model=model)
    exponential = search_exponential(surfacing).profile
    min_time = plan_min_time(surfacing)
    dive = plan_min_time(ManeuverRequest(20.0, 600.0, model=model))
    grid = list(_retargets('exp300', exponential, (150.0, 400.0, 'stop')))
    grid += _retargets('mt300', min_time, (150.0, 400.0, 'stop'))
    grid += _retargets('dive', dive, (300.0, 900.0, 'stop'))
    for velocity in (-0.3, 0.3):
        for sign in (1.0, -1.0):
            grid.append((f'u0 {sign * model.u_max:+.1e}, 300 m at {velocity:+g} m/s -> 150 m',
                         ManeuverRequest(300.0, 150.0, velocity, 0.0, sign * model.u_max,
                                         model)))
    return grid


def grid_rows(rate_limit_per_s=DEFAULT_RATE_LIMIT_PER_S, model=DepthModel()):
    """
    Plan every grid case; return one dict per case.

    Keys: ``label``, ``request``, ``bound_s``, ``min_time_s`` (None when no min-time plan
    exists), ``ratio`` and ``plan_ms`` (wall time of ``plan_min_time``).
    """
    rows = []
    for label, request in switch_grid(model):
        bound = time_optimal_bound(request).total_time_s
        started = time.perf_counter()
        try:
            t_f = plan_min_time(request, rate_limit_per_s).duration_s
        except NoAdmissibleProfile:
            t_f = None
        rows.append({'label': label, 'request': request, 'bound_s': bound, 'min_time_s': t_f,
                     'ratio': None if t_f is None else t_f / bound,
                     'plan_ms': (time.perf_counter() - started) * 1e3})
    return rows


def _end_map(model, total_s, n_intervals):
    """
    Return ``(G, Phi)``: end state = ``Phi @ x0 + G @ u_nodes`` for a piecewise-linear u.

    ``u_nodes`` ``(n + 1,)`` are the command at the grid nodes [m/s^3]; exact transitions.
    """
    step = total_s / n_intervals
    one = transitions(model.damping_per_s, np.array([step]))[0]
    at_left, at_right = one[:, 3] - one[:, 4] / step, one[:, 4] / step
    after = transitions(model.damping_per_s,
                        total_s - step * np.arange(1, n_intervals + 1))[:, :, :3]
    gain = np.zeros((3, n_intervals + 1))
    gain[:, :-1] += np.einsum('nij,j->in', after, at_left)
    gain[:, 1:] += np.einsum('nij,j->in', after, at_right)
    return gain, transitions(model.damping_per_s, np.array([total_s]))[0][:, :3]


def rate_limited_feasible(request, total_s, rate_limit_per_s, n_intervals):
    """Return whether a grid command of length ``total_s`` [s] stops on the target (LP)."""
    from scipy.optimize import linprog
    from scipy.sparse import diags, vstack
    limit = request.limit
    gain, free = _end_map(request.model, total_s, n_intervals)
    start = np.array([request.start_depth_m - request.target_depth_m,
                      request.start_velocity_mps, request.start_acceleration_mps2])
    start_u = 0.0 if request.start_u is None else request.start_u
    rate_step = rate_limit_per_s * total_s / n_intervals
    differences = diags([np.ones(n_intervals - 1), -np.ones(n_intervals - 1)], [0, -1],
                        shape=(n_intervals, n_intervals - 1))
    shift = np.zeros(n_intervals)
    shift[0] = start_u
    result = linprog(np.zeros(n_intervals - 1),
                     A_ub=vstack([differences, -differences]).tocsr() * limit,
                     b_ub=np.concatenate((rate_step + shift, rate_step - shift)),
                     A_eq=gain[:, 1:-1] * limit, b_eq=-free @ start - gain[:, 0] * start_u,
                     bounds=[(-1.0, 1.0)] * (n_intervals - 1), method='highs')
    return result.status == 0


def rate_limited_optimum(request, rate_limit_per_s=DEFAULT_RATE_LIMIT_PER_S, step_s=0.05,
                         relative_tolerance=1e-4):
    """
    Return the shortest ``t_f`` [s] of a grid command that stops on the target (bisection).

    The grid has about ``step_s`` seconds per interval (at least 200 intervals); a grid
    command is one admissible command among all, so the answer approaches the rate-limited
    minimum from above as ``step_s`` shrinks. The depth floor is not imposed.

    It is the grid's independent yardstick: the shortest ``t_f`` for which a linear program
    finds any piecewise-linear command within ``|u|``, the rate limit and ``u(0) = u0``
    that ends at rest on the target. It knows nothing of the planner's pulses; where the
    planner's ``t_f`` exceeds 1.05 x the bound, it shows that the rate limit itself costs
    that much.
    """
    low = time_optimal_bound(request).total_time_s
    high = 1.2 * low

    def feasible(total_s):
        return rate_limited_feasible(request, total_s, rate_limit_per_s,
                                     max(200, int(total_s / step_s)))

    while not feasible(high):
        low, high = high, 1.5 * high
    while high - low > relative_tolerance * high:
        middle = 0.5 * (low + high)
        low, high = (low, middle) if feasible(middle) else (middle, high)
    return high
