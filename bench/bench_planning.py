"""
Planning speed and quality: direct search vs the paper's two loops, and the fitted laws.

Prints, from one run: the search's t_f at 100 m and its median planning time beside a
faithful two-loop grid search of the paper's kind (1 s in t_f, 1e-5 1/s in k, u sampled
every second), their ratio; the fitted laws' median planning time and, at every depth
from 100 to 1000 m in 10 m steps, t_f against the search and max |u| against u_max.
"""

import os
import statistics
import time

from subdive_ros.core.fitted_laws import load_laws
from subdive_ros.core.model import DepthModel
from subdive_ros.core.planner import plan_maneuver
from subdive_ros.core.search import ManeuverRequest, paper_grid_search, search_exponential

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'


def median_time_s(function, repeats):
    """Return the median wall time of ``function()`` over ``repeats`` calls [s]."""
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        function()
        times.append(time.perf_counter() - started)
    return statistics.median(times)


def main():
    """Print the planning figures."""
    model = DepthModel()
    request = ManeuverRequest(100.0)
    result = search_exponential(request)
    search_s = median_time_s(lambda: search_exponential(request), 30)
    started = time.perf_counter()
    grid_t_f, grid_k = paper_grid_search(100.0)
    grid_s = time.perf_counter() - started
    print('direct search, 100 m')
    print(f'  t_f {result.t_f_s:.3f} s (paper 580 s), k {result.k_per_s:.6e} 1/s, '
          f'max |u| {result.profile.max_abs_u:.6g}')
    print(f'  median planning time {search_s * 1e3:.2f} ms (target < 20 ms)')
    print(f"  paper's two-loop grid: t_f {grid_t_f:.0f} s, k {grid_k:.2e}"
          f' 1/s, {grid_s:.2f} s -> {grid_s / search_s:.0f}x slower than the search')

    laws = load_laws()
    fitted_s = median_time_s(lambda: plan_maneuver(request, 'fitted', laws), 200)
    worst_ratio, worst_u, methods = 0.0, 0.0, set()
    for depth in range(100, 1001, 10):
        depth_request = ManeuverRequest(float(depth))
        plan = plan_maneuver(depth_request, 'fitted', laws)
        methods.add(plan.method)
        ratio = plan.trajectory.t_f_s / search_exponential(depth_request).t_f_s - 1.0
        worst_ratio = max(worst_ratio, abs(ratio))
        worst_u = max(worst_u, plan.trajectory.max_abs_u)
    print('fitted laws, 100 .. 1000 m every 10 m')
    print(f'  median planning time {fitted_s * 1e3:.3f} ms (target < 1 ms)')
    print(f'  worst |t_f / t_f(search) - 1| = {worst_ratio * 100:.3f} % (target < 1 %)')
    print(f'  max |u| {worst_u:.6g} <= u_max {model.u_max:g}: {worst_u <= model.u_max}; '
          f'methods used: {sorted(methods)}')


if __name__ == '__main__':
    main()
