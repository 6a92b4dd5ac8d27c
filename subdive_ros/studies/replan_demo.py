"""
Replanning in flight with a continuous command, at the level of the numerical core.

A maneuver to a first target is flown on the reference; at ``switch_time_s`` a new target
arrives. ``planner.replan`` starts the new plan from the reference state at the switch
with ``u_ref(0)`` of the old plan there (the 8-term profile), so the spliced ``u_ref``
has no step: with ``method`` ``'search'`` the 8-term exponential profile, with
``'min-time'`` the rate-limited family ramping from the command in force. The first plan
keeps ``first_share`` of the limit (default 0.8): from a state where ``u_ref`` is at the
full limit, the 8-term family often has no admissible continuation. Both plans respect
``u_limit``. ``replan_sweep`` moves the switch along the first plan and compares each
replan's time to the bang-bang bound from the same reference state.
"""

from dataclasses import dataclass

import numpy as np

from ..core.min_time import time_optimal_bound
from ..core.model import DepthModel
from ..core.planner import plan_maneuver, replan
from ..core.search import ManeuverRequest, NoAdmissibleProfile

SWEEP_METHODS = ('search', 'min-time')
"""The replan families the sweep compares: the 8-term exponential, and min-time."""


@dataclass(frozen=True, eq=False)
class ReplanDemo:
    """
    The spliced reference: times ``(n,)`` [s], states ``(3, n)``, ``u_ref`` ``(n,)`` [m/s^3].

    ``first``/``second`` are the two trajectories; the second runs from ``switch_time_s``.
    """

    times_s: np.ndarray
    states: np.ndarray
    u: np.ndarray
    switch_time_s: float
    first: object
    second: object
    u_limit: float

    @property
    def command_jump_mps3(self):
        """Return ``|u_second(0) - u_first(t_switch)|`` [m/s^3] (0 up to round-off)."""
        return float(abs(self.second.u(0.0) - self.first.u(self.switch_time_s)))


def _first_plan(start_depth_m, first_target_m, model, limit, first_share):
    """Return the exponential plan flown before the switch."""
    return plan_maneuver(ManeuverRequest(start_depth_m, first_target_m, model=model,
                                         u_limit=first_share * limit), 'search').trajectory


def replan_demo(start_depth_m=300.0, first_target_m=0.0, second_target_m=150.0,
                switch_fraction=0.4, model=DepthModel(), u_limit=None, first_share=0.8,
                sample_period_s=0.1, method='search'):
    """
    Plan to ``first_target_m``, switch at ``switch_fraction`` of it to ``second_target_m``.

    The replan uses ``method`` (``planner.replan``). Returns a ``ReplanDemo`` sampled every
    ``sample_period_s`` to the end of the second plan. Raises
    ``search.NoAdmissibleProfile`` if no admissible replan exists.
    """
    limit = model.u_max if u_limit is None else u_limit
    first = _first_plan(start_depth_m, first_target_m, model, limit, first_share)
    switched = replan(first, float(switch_fraction * first.duration_s), second_target_m, limit,
                      method)
    switch, second = switched.switch_after_start_s, switched.plan.trajectory
    end = switch + second.duration_s
    times = np.append(np.arange(0.0, end, sample_period_s), end)
    before = times < switch
    states = np.where(before, first.states(times), second.states(times - switch))
    u = np.where(before, first.u(times), second.u(times - switch))
    return ReplanDemo(times, states, u, switch, first, second, limit)


def replan_sweep(start_depth_m=300.0, first_target_m=0.0, second_target_m=150.0,
                 fractions=tuple(np.linspace(0.04, 0.96, 24)), model=DepthModel(),
                 u_limit=None, first_share=0.8):
    """
    Replan at switch times along the first plan with each of ``SWEEP_METHODS``.

    Returns one dict per switch: ``switch_s`` [s since the first plan's start], ``bound_s``
    (the bang-bang bound from the reference state there), and per method ``<method>_s``,
    the time from the requested switch to rest on the new target (delay included; None
    when no replan exists), ``<method>_ratio`` (that over the bound) and
    ``<method>_jump`` (the command step at the switch [m/s^3]).
    """
    limit = model.u_max if u_limit is None else u_limit
    first = _first_plan(start_depth_m, first_target_m, model, limit, first_share)
    rows = []
    for fraction in fractions:
        switch = float(fraction * first.duration_s)
        depth, velocity, acceleration = (float(x) for x in first.states(switch))
        bound = time_optimal_bound(ManeuverRequest(depth, second_target_m, velocity,
                                                   acceleration, model=model,
                                                   u_limit=limit)).total_time_s
        row = {'switch_s': switch, 'bound_s': bound}
        for method in SWEEP_METHODS:
            key = method.replace('-', '_')
            try:
                result = replan(first, switch, second_target_m, limit, method)
            except NoAdmissibleProfile:
                row.update({f'{key}_s': None, f'{key}_ratio': None, f'{key}_jump': None})
                continue
            total = result.switch_after_start_s - switch + result.plan.trajectory.duration_s
            row.update({f'{key}_s': total, f'{key}_ratio': total / bound,
                        f'{key}_jump': result.command_jump})
        rows.append(row)
    return rows


def _plot_sweep(axis, sweep):
    """Draw t_f / bound against the switch time for each method of the sweep."""
    switches = [row['switch_s'] for row in sweep]
    for method, label, color in (('search', '8-term exponential', 'tab:blue'),
                                 ('min_time', 'min-time', 'tab:red')):
        ratios = [np.nan if row[f'{method}_ratio'] is None else row[f'{method}_ratio']
                  for row in sweep]
        axis.plot(switches, ratios, marker='o', markersize=3, color=color, label=label)
    axis.axhline(1.05, color='k', linestyle=':', linewidth=1.0, label='1.05 x bound')
    axis.set_yscale('log')
    axis.set_xlabel('switch time [s]')
    axis.set_ylabel('replan t_f / bang-bang bound')
    axis.grid(True, which='both', alpha=0.3)
    axis.legend(fontsize='small')


def plot_replan(demo, path, title='Replanning with a continuous command', sweep=None,
                compare=None):
    """
    Plot the spliced reference (depth, velocity, acceleration, ``u_ref``); return ``path``.

    ``compare`` (another ``ReplanDemo``, e.g. the other method's) is drawn beside it; with
    ``sweep`` (``replan_sweep``'s rows), a fifth panel draws each method's replan time
    over the bound against the switch time.
    """
    import matplotlib
    matplotlib.use('Agg')
    from matplotlib import pyplot

    if sweep is None:
        figure, axes = pyplot.subplots(2, 2, figsize=(11, 7.5), sharex=True)
        axes = axes.ravel()
    else:
        figure = pyplot.figure(figsize=(11, 11))
        grid = figure.add_gridspec(3, 2)
        axes = [figure.add_subplot(grid[0, 0])]
        axes += [figure.add_subplot(grid[r, c], sharex=axes[0]) for r, c in
                 ((0, 1), (1, 0), (1, 1))]
        _plot_sweep(figure.add_subplot(grid[2, :]), sweep)
    labels = ('(a) depth [m]', '(b) velocity [m/s]', '(c) acceleration [m/s$^2$]',
              '(d) u_ref [m/s$^3$]')
    drawn = [(demo, 'tab:red', '-')] + ([] if compare is None else
                                        [(compare, 'tab:blue', '--')])
    for row, (axis, label) in enumerate(zip(axes, labels)):
        for each, color, style in drawn:
            axis.plot(each.times_s, each.states[row] if row < 3 else each.u, color=color,
                      linestyle=style, label=f'replan: {each.second.family}')
        axis.axvline(demo.switch_time_s, color='k', linestyle=':', linewidth=1.0,
                     label='new target')
        axis.set_ylabel(label)
        axis.grid(True, alpha=0.3)
    for sign in (1.0, -1.0):
        axes[3].axhline(sign * demo.u_limit, color='k', linestyle=':', linewidth=1.0)
    axes[0].invert_yaxis()
    axes[0].legend(fontsize='small')
    for axis in axes[2:]:
        axis.set_xlabel('time [s]')
    figure.suptitle(title)
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    pyplot.close(figure)
    return path
