"""
The planners side by side: exponential, min-time and the bang-bang bound, from rest.

``subdive compare`` and ``bench/bench_min_time.py`` print these tables; the plot draws
the three commands against time.
"""

import numpy as np

from ..core.min_time import DEFAULT_RATE_LIMIT_PER_S, plan_min_time, time_optimal_bound
from ..core.model import DepthModel
from ..core.search import ManeuverRequest, search_exponential

PAPER_TIMES_S = {100.0: 580.0}
"""The surfacing times the paper reports [s], by start depth [m]."""


def compare_planners(depths=(100, 200, 500, 1000), model=DepthModel(),
                     rate_limit_per_s=DEFAULT_RATE_LIMIT_PER_S):
    """
    Return one row (a dict) per start depth [m], surfacing from rest, of the planners' times.

    Keys: ``depth_m``, ``paper_s`` (the paper's reported time, or None), ``exponential_s``
    (the fastest admissible exponential profile), ``min_time_s``, ``bound_s`` and the
    ratios ``exponential_ratio`` and ``min_time_ratio`` to the bound.
    """
    rows = []
    for depth in depths:
        request = ManeuverRequest(start_depth_m=float(depth), model=model)
        bound = time_optimal_bound(request).total_time_s
        exponential = search_exponential(request).t_f_s
        min_time = plan_min_time(request, rate_limit_per_s).duration_s
        rows.append({'depth_m': float(depth), 'paper_s': PAPER_TIMES_S.get(float(depth)),
                     'exponential_s': exponential, 'min_time_s': min_time, 'bound_s': bound,
                     'exponential_ratio': exponential / bound, 'min_time_ratio': min_time / bound})
    return rows


def format_comparison(rows):
    """Return the rows of ``compare_planners`` as a text table (times in s)."""
    lines = ['depth_m  paper_s  exponential_s  min_time_s  bound_s  exp/bound  min/bound']
    for row in rows:
        paper = '-' if row['paper_s'] is None else f'{row["paper_s"]:.0f}'
        lines.append(f'{row["depth_m"]:7.0f}  {paper:>7}  {row["exponential_s"]:13.1f}  '
                     f'{row["min_time_s"]:10.1f}  {row["bound_s"]:7.1f}  '
                     f'{row["exponential_ratio"]:9.4f}  {row["min_time_ratio"]:9.4f}')
    return '\n'.join(lines)


def rate_limit_sweep(depth_m, rates_per_s=(2.5e-6, 5e-6, 1e-5, 5e-5), model=DepthModel()):
    """
    Return, per rate limit [m/s^3 per s], how far the min-time plan is from the bound.

    One dict per rate: ``rate_per_s``, ``min_time_s``, ``bound_s``, ``gap_s`` and ``ratio``,
    surfacing from rest at ``depth_m``. The gap shrinks as the rate limit is raised.
    """
    request = ManeuverRequest(start_depth_m=float(depth_m), model=model)
    bound = time_optimal_bound(request).total_time_s
    sweep = []
    for rate in rates_per_s:
        duration = plan_min_time(request, rate).duration_s
        sweep.append({'rate_per_s': rate, 'min_time_s': duration, 'bound_s': bound,
                      'gap_s': duration - bound, 'ratio': duration / bound})
    return sweep


def plot_u_profiles(depth_m, path, model=DepthModel(),
                    rate_limit_per_s=DEFAULT_RATE_LIMIT_PER_S):
    """
    Draw ``u(t)`` of the exponential, min-time and bang-bang plans from ``depth_m`` to a PNG.

    Returns ``path``. matplotlib is imported here, with the Agg backend, so that the
    planners never need it.
    """
    import matplotlib
    matplotlib.use('Agg')
    from matplotlib import pyplot

    request = ManeuverRequest(start_depth_m=float(depth_m), model=model)
    bound = time_optimal_bound(request)
    exponential = search_exponential(request).profile
    min_time = plan_min_time(request, rate_limit_per_s)
    end = max(exponential.duration_s, min_time.duration_s) * 1.02
    times = np.linspace(0.0, end, 4001)
    figure, axes = pyplot.subplots(figsize=(9, 4.5))
    for trajectory, label in ((exponential, f'exponential ({exponential.duration_s:.0f} s)'),
                              (min_time, f'min-time ({min_time.duration_s:.0f} s)'),
                              (bound, f'bang-bang bound ({bound.total_time_s:.0f} s)')):
        axes.plot(times, trajectory.u(times), label=label)
    axes.set_xlabel('time [s]')
    axes.set_ylabel('u [m/s^3]')
    axes.set_title(f'Command to surface from {depth_m:g} m')
    axes.grid(True)
    axes.legend()
    figure.savefig(path, dpi=120, bbox_inches='tight')
    pyplot.close(figure)
    return path
