"""
Replanning in flight with a continuous command, at the level of the numerical core.

A maneuver to a first target is flown on the reference; at ``switch_time_s`` a new target
arrives. ``planner.replan`` starts the new plan from the reference state at the switch
with ``u_ref(0)`` of the old plan there (the 8-term profile), so the spliced ``u_ref``
has no step. The first plan keeps ``first_share`` of the
limit (default 0.8): from a state where ``u_ref`` is at the full limit, the 8-term family
often has no admissible continuation. Both plans respect ``u_limit``.
"""

from dataclasses import dataclass

import numpy as np

from ..core.model import DepthModel
from ..core.planner import plan_maneuver, replan
from ..core.search import ManeuverRequest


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


def replan_demo(start_depth_m=300.0, first_target_m=0.0, second_target_m=150.0,
                switch_fraction=0.4, model=DepthModel(), u_limit=None, first_share=0.8,
                sample_period_s=0.1):
    """
    Plan to ``first_target_m``, switch at ``switch_fraction`` of it to ``second_target_m``.

    Returns a ``ReplanDemo`` sampled every ``sample_period_s`` to the end of the second
    plan. Raises ``search.NoAdmissibleProfile`` if no admissible replan exists.
    """
    limit = model.u_max if u_limit is None else u_limit
    first = plan_maneuver(ManeuverRequest(start_depth_m, first_target_m, model=model,
                                          u_limit=first_share * limit), 'search').trajectory
    switched = replan(first, float(switch_fraction * first.duration_s), second_target_m, limit)
    switch, second = switched.switch_after_start_s, switched.plan.trajectory
    end = switch + second.duration_s
    times = np.append(np.arange(0.0, end, sample_period_s), end)
    before = times < switch
    states = np.where(before, first.states(times), second.states(times - switch))
    u = np.where(before, first.u(times), second.u(times - switch))
    return ReplanDemo(times, states, u, switch, first, second, limit)


def plot_replan(demo, path, title='Replanning with a continuous command'):
    """Plot the spliced reference (depth, velocity, acceleration, ``u_ref``); return ``path``."""
    import matplotlib
    matplotlib.use('Agg')
    from matplotlib import pyplot

    figure, axes = pyplot.subplots(2, 2, figsize=(11, 7.5), sharex=True)
    axes = axes.ravel()
    labels = ('(a) depth [m]', '(b) velocity [m/s]', '(c) acceleration [m/s$^2$]',
              '(d) u_ref [m/s$^3$]')
    for row, (axis, label) in enumerate(zip(axes, labels)):
        axis.plot(demo.times_s, demo.states[row] if row < 3 else demo.u, color='tab:red')
        axis.axvline(demo.switch_time_s, color='k', linestyle='--', linewidth=1.0,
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
