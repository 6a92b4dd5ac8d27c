"""
How fast a stop is planned from any point of a plan, and where each fallback leaves the vehicle.

Prints (1) the planning time of ``~/hold``'s stop (``planner.replan`` with no target) at
58 points along plans from 10, 30, 100 and 1000 m (fitted and min-time) and along a
replan of each: worst and median (goal: worst under 50 ms), and the worst duration over
the bang-bang bound to rest (goal: at most 1.05) where that bound keeps below the
surface (where it does not, the stop keeps to the surface and is slower); (2) for each
fallback, from faults at a quarter, half and three quarters of the 30 m and 100 m
plans, the time from the fault to rest (|v| < 1e-4 m/s) and the depth travelled
meanwhile, flown on the exact model at 10 Hz: the plant's failsafe after its 1 s
command timeout (controller killed or deactivated, link cut, a second ``/clock``), the
plan in force (planner killed), a stop within a tenth of ``u_max`` (``u_max``
lowered; '-' where that is refused).
Run: ``.venv/bin/python bench/bench_stops.py`` (``--quick``: fewer points).
"""

import argparse
from dataclasses import replace
import time

import numpy as np
from subdive_ros.control.failsafe import Failsafe
from subdive_ros.control.plan_schedule import stop_within
from subdive_ros.core.fitted_laws import load_laws
from subdive_ros.core.model import DepthModel
from subdive_ros.core.planner import plan_maneuver, replan
from subdive_ros.core.search import ManeuverRequest, NoAdmissibleProfile
from subdive_ros.core.stops import plan_stop, stop_bound

MODEL = DepthModel()
STEP_S = 0.1
TIMEOUT_S = 1.0
REST_MPS = 1e-4


def plans():
    """Return the labelled plans the holds are taken along: ``[(label, trajectory)]``."""
    laws = load_laws()
    found = []
    for depth_m in (10.0, 30.0, 100.0, 1000.0):
        for method in ('fitted', 'min-time'):
            trajectory = plan_maneuver(ManeuverRequest(depth_m), method, laws).trajectory
            found.append((f'{depth_m:g} m {method}', trajectory))
            switch_s = 0.3 * trajectory.duration_s
            found.append((f'{depth_m:g} m {method} replan',
                          replan(trajectory, switch_s, 0.5 * depth_m).plan.trajectory))
    return found


def print_holds(points):
    """Print the planning time and the bound ratio of stops along every plan."""
    times_ms, cpu_ms, worst_ratio, floor_bound, refused = [], [], 0.0, 0, 0
    for label, trajectory in plans():
        for since_s in np.linspace(0.0, trajectory.duration_s, points + 2)[1:-1]:
            started, cpu = time.perf_counter(), time.process_time()
            try:
                stop = replan(trajectory, since_s, None).plan.trajectory
            except NoAdmissibleProfile:  # rising too fast: the plan in force is the stop
                stop = None
            times_ms.append((time.perf_counter() - started) * 1e3)
            cpu_ms.append((time.process_time() - cpu) * 1e3)
            depth, velocity, acceleration = trajectory.states(since_s)
            request = ManeuverRequest(depth, depth, velocity, acceleration)
            if plan_stop(replace(request, depth_floor_m=None)).min_depth_m < 0.0:
                floor_bound += 1  # the bound rises above the surface: not a stop here
                refused += stop is None
                continue
            worst_ratio = max(worst_ratio, stop.duration_s / stop_bound(request).total_time_s)
    print(f'holds: {len(times_ms)} stops, planning worst {max(times_ms):.1f} ms wall, '
          f'{max(cpu_ms):.1f} ms CPU (goal < 50), median {np.median(times_ms):.1f} ms wall; '
          f'worst duration {worst_ratio:.4f} x the bound (goal <= 1.05), over the '
          f'{len(times_ms) - floor_bound} points where the bound keeps below the surface '
          f'({floor_bound} where it does not; of those, {refused} answered by the plan in '
          'force)')


def fly(command, state, seconds):
    """Fly ``command(t_s, state)`` on the exact model; return the time to rest, depths."""
    x, depths = np.asarray(state, float), [float(state[0])]
    for k in range(round(seconds / STEP_S)):
        x = MODEL.step_held(x, command(k * STEP_S, x), STEP_S)
        depths.append(float(x[0]))
        if abs(x[1]) < REST_MPS and abs(x[2]) < 1e-6:
            return (k + 1) * STEP_S, np.array(depths)
    return np.inf, np.array(depths)


def failsafe_after_timeout(trajectory, since_s):
    """Return the time to rest and depths of the plant's failsafe after its timeout."""
    failsafe = Failsafe(MODEL, MODEL.u_max, STEP_S)
    held = trajectory.u_integral(since_s - STEP_S, since_s) / STEP_S

    def command(t_s, x):
        if t_s < TIMEOUT_S:
            return held
        if not failsafe.engaged:
            failsafe.engage(t_s, x, held)
        return failsafe.command(t_s, x, STEP_S)
    return fly(command, trajectory.states(since_s), 3000.0)


def plan_in_force(trajectory, since_s):
    """Return the time to rest and depths when the plan in force is flown to its end."""
    return fly(lambda t_s, x: trajectory.u_integral(since_s + t_s, since_s + t_s + STEP_S)
               / STEP_S, trajectory.states(since_s), trajectory.duration_s - since_s + 10.0)


def stop_at_a_tenth(trajectory, since_s):
    """Return the time to rest and depths of a stop within a tenth of ``u_max``, or None."""
    try:
        stop = stop_within(trajectory, since_s, 0.1 * MODEL.u_max)
    except ValueError:
        return None
    return fly(lambda t_s, x: stop.u_integral(t_s, t_s + STEP_S) / STEP_S,
               trajectory.states(since_s), stop.duration_s + 10.0)


def print_fallbacks():
    """Print, per fallback and fault point, the time to rest and the depth travelled."""
    laws = load_laws()
    print(f'{"fallback":38s} {"plan":>6s} {"fault at":>9s} {"to rest [s]":>12s} '
          f'{"travelled [m]":>14s} {"min depth [m]":>14s}')
    fallbacks = (('plant failsafe (controller lost)', failsafe_after_timeout),
                 ('plan in force (planner killed)', plan_in_force),
                 ('stop within u_max / 10', stop_at_a_tenth))
    for depth_m in (30.0, 100.0):
        trajectory = plan_maneuver(ManeuverRequest(depth_m), 'fitted', laws).trajectory
        for share in (0.25, 0.5, 0.75):
            since_s = share * trajectory.duration_s
            for name, flown in fallbacks:
                result = flown(trajectory, since_s)
                if result is None:
                    print(f'{name:38s} {depth_m:4.0f} m {since_s:7.1f} s {"-":>12s} '
                          f'{"refused":>14s}')
                    continue
                rest_s, depths = result
                print(f'{name:38s} {depth_m:4.0f} m {since_s:7.1f} s {rest_s:12.1f} '
                      f'{abs(depths[-1] - depths[0]):14.3f} {depths.min():14.4f}')


def main():
    """Print the hold planning figures, then the fallbacks'."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--quick', action='store_true', help='10 points a plan, not 58')
    arguments = parser.parse_args()
    print_holds(10 if arguments.quick else 58)
    print_fallbacks()


if __name__ == '__main__':
    main()
