"""
The ``subdive`` command: plan, search, fit, simulate, run Monte Carlo, and fly missions.

Every subcommand prints a human-readable report by default and one JSON object with
``--json``. Bad arguments give one line on stderr and exit code 2, never a traceback.
"""

import math
import signal
import sys
import time

from .arguments import (depth_arg, finite_arg, fraction_arg, OneLineParser, positive_arg,
                        rate_hz_arg, target_depth_arg)
from .reports import print_report
from .. import __version__
from ..core.model import DepthModel
from ..core.search import ManeuverRequest, NoAdmissibleProfile

DESCRIPTION = ('Minimum-time submarine depth maneuvers: plan, search, fit, simulate, '
               'Monte Carlo, compare, and fly missions over ROS 2.')


def _add_request_arguments(parser):
    parser.add_argument('--depth', type=depth_arg, required=True,
                        help='start depth [m, positive down]')
    parser.add_argument('--target-depth', type=target_depth_arg, default=0.0,
                        help='target depth [m] (default: the surface, 0)')
    parser.add_argument('--start-velocity', type=finite_arg, default=0.0,
                        help='start velocity [m/s, positive down] (default 0)')
    parser.add_argument('--start-acceleration', type=finite_arg, default=0.0,
                        help='start acceleration [m/s^2] (default 0)')
    parser.add_argument('--start-u', type=finite_arg, default=None,
                        help='command in force at the start [m/s^3], |U| <= the limit: the '
                             'plan starts from it (min-time ramps from it; the search adds '
                             'the 8th term); default: not prescribed (min-time from 0)')
    parser.add_argument('--margin', type=fraction_arg, default=0.0,
                        help='share of u_max left unused by the plan, for feedback (0..1)')
    parser.add_argument('--json', action='store_true', help='print one JSON object')


def _request(args):
    model = DepthModel()
    return ManeuverRequest(args.depth, args.target_depth, args.start_velocity,
                           args.start_acceleration, args.start_u, model=model,
                           u_limit=model.u_max * (1.0 - args.margin))


def _planprint_report(plan):
    trajectory = plan.trajectory
    report = {'method': plan.method, 'note': plan.note, 't_f': trajectory.duration_s,
              'k': getattr(trajectory, 'k_per_s', None), 'coefficients': None,
              'max_abs_u': trajectory.max_abs_u, 'u_limit': plan.u_limit,
              'start_depth': trajectory.start_depth_m, 'target_depth': trajectory.target_depth_m,
              'min_depth': trajectory.min_depth_m}
    if trajectory.family == 'exponential' and trajectory.k_per_s != 0.0:
        report['coefficients'] = [float(c) for c in trajectory.paper_coefficients()]
    report['fields'] = {name: value if math.isfinite(value) else None
                        for name, value in plan.to_fields().items()}
    return report


def _plan_lines(report):
    lines = [f'method      {report["method"]}  ({report["note"]})',
             f't_f         {report["t_f"]:.3f} s',
             f'max |u|     {report["max_abs_u"]:.6g} m/s^3 (limit {report["u_limit"]:.6g})',
             f'min depth   {report["min_depth"]:.6g} m']
    if report['k'] is not None:
        lines.insert(2, f'k           {report["k"]:.6e} 1/s  (k t_f = '
                        f'{report["k"] * report["t_f"]:.4f})')
    if report['coefficients'] is not None:
        lines.extend(f'C_{m}         {c: .9e} m'
                     for m, c in enumerate(report['coefficients'], start=1))
    return lines


def cmd_plan(args):
    """
    Plan one maneuver with the chosen method.

    The JSON report's ``fields`` are the plan message's named numbers, as the planner node
    publishes them (``Plan.to_fields``), NaN written as ``null``: ``plan_from_fields``
    rebuilds and checks the plan from them.
    """
    from ..core.fitted_laws import load_laws
    from ..core.planner import plan_maneuver
    laws = load_laws(args.laws) if args.method == 'fitted' else None
    plan = plan_maneuver(_request(args), args.method, laws)
    report = _planprint_report(plan)

    def draw(path):
        from ..studies.plotting import plot_plan
        plot_plan(plan.trajectory, path, title=f'{plan.method} plan from '
                  f'{args.depth:g} m to {args.target_depth:g} m: t_f = {report["t_f"]:.1f} s')
    return print_report(args, report, _plan_lines(report), draw)


def cmd_search(args):
    """Run the direct search (and optionally the paper's two-loop grid beside it)."""
    from ..core.search import paper_grid_search, search_exponential
    started = time.perf_counter()
    result = search_exponential(_request(args))
    elapsed_s = time.perf_counter() - started
    report = {'t_f': result.t_f_s, 'k': result.k_per_s, 'max_abs_u': result.profile.max_abs_u,
              'evaluations': result.evaluations, 'search_time_ms': elapsed_s * 1e3}
    lines = [f't_f         {result.t_f_s:.3f} s', f'k           {result.k_per_s:.6e} 1/s',
             f'max |u|     {result.profile.max_abs_u:.6g} m/s^3',
             f'search      {result.evaluations} shapes in {elapsed_s * 1e3:.1f} ms']
    if args.paper_grid:
        started = time.perf_counter()
        grid_t_f, grid_k = paper_grid_search(args.depth)
        grid_s = time.perf_counter() - started
        report.update({'paper_grid_t_f': grid_t_f, 'paper_grid_k': grid_k,
                       'paper_grid_time_ms': grid_s * 1e3})
        lines.append(f'paper grid  t_f {grid_t_f:.1f} s, k {grid_k:.3e} 1/s in {grid_s:.1f} s '
                     f'({grid_s / elapsed_s:.0f}x slower)')
    return print_report(args, report, lines)


def cmd_fit(args):
    """Fit the power laws to searches at the given depths; optionally write the YAML."""
    from ..core.fitted_laws import default_laws_path, fit_laws, save_laws
    result = fit_laws(tuple(args.depths))
    laws = result.laws
    rows = [{'depth': h, 'search_t_f': t, 'law_t_f': float(laws.t_f(h)), 'search_k': k,
             'law_k': float(laws.k(h))}
            for h, t, k in zip(args.depths, result.search_t_f_s, result.search_k_per_s)]
    report = {'t_f_law': {'coefficient': laws.t_f.coefficient, 'exponent': laws.t_f.exponent},
              'k_law': {'coefficient': laws.k.coefficient, 'exponent': laws.k.exponent},
              'rows': rows}
    lines = [f't_f = {laws.t_f.coefficient:.6g} * h0^{laws.t_f.exponent:.6f} s',
             f'k   = {laws.k.coefficient:.6g} * h0^{laws.k.exponent:.6f} 1/s',
             'depth m   search t_f s   law t_f s   error %   search k 1/s   law k 1/s']
    lines.extend(f'{r["depth"]:7.0f}   {r["search_t_f"]:12.3f}   {r["law_t_f"]:9.3f}   '
                 f'{(r["law_t_f"] / r["search_t_f"] - 1) * 100:7.3f}   {r["search_k"]:12.4e}'
                 f'   {r["law_k"]:9.4e}' for r in rows)
    if args.write is not None:
        path = args.write or default_laws_path()
        save_laws(laws, path, result)
        report['written'] = str(path)
        lines.append(f'written to {path}')
    return print_report(args, report, lines)


def _rate_period_s(rate_hz):
    return None if rate_hz == 0.0 else 1.0 / rate_hz


def _simulationprint_report(result):
    return {'final_depth_error': float(result.final_error[0]),
            'final_velocity_error': float(result.final_error[1]),
            'final_acceleration_error': float(result.final_error[2]),
            'max_abs_u': result.max_abs_u, 'u_max': result.u_max,
            'surfacing_time': None if math.isnan(result.surfacing_time_s)
            else result.surfacing_time_s}


def _simulation_lines(name, report):
    surfacing = report['surfacing_time']
    return [f'{name}:',
            '  surfacing time (0.1 m band)  '
            + ('never' if surfacing is None else f'{surfacing:.1f} s'),
            f'  final depth error            {report["final_depth_error"]:.3e} m',
            f'  final velocity error         {report["final_velocity_error"]:.3e} m/s',
            f'  final acceleration error     {report["final_acceleration_error"]:.3e} m/s^2',
            f'  max |u|                      {report["max_abs_u"]:.6g} m/s^3 '
            f'(u_max {report["u_max"]:.6g})']


def cmd_simulate(args):
    """Simulate one maneuver offline: planned feedforward and/or the linear baseline."""
    from ..core.fitted_laws import load_laws
    from ..studies.linear_baseline import default_omega_per_s, LinearBaseline
    from ..core.planner import plan_maneuver
    from ..studies.simulation import simulate_feedforward, simulate_linear_baseline
    period_s = _rate_period_s(args.rate)
    request = _request(args)
    plan = plan_maneuver(request, args.method, load_laws() if args.method == 'fitted' else None)
    feedforward = simulate_feedforward(plan.trajectory, control_period_s=period_s,
                                       hold=args.hold, label=f'planned ({plan.method})')
    report = {'plan': _planprint_report(plan), 'feedforward': _simulationprint_report(feedforward)}
    lines = _plan_lines(report['plan'])[:4]
    lines += _simulation_lines(feedforward.label, report['feedforward'])
    baseline_result = None
    if args.linear:
        omega = args.omega or default_omega_per_s(request.model, args.depth - args.target_depth)
        baseline = LinearBaseline(omega, request.model, saturate=not args.unsaturated)
        baseline_result = simulate_linear_baseline(
            baseline, args.depth, args.target_depth, duration_s=args.linear_duration,
            control_period_s=period_s,
            label=f'linear baseline (omega {omega:.4g} 1/s'
                  + (', unsaturated)' if args.unsaturated else ', saturated)'))
        report['linear'] = {'omega': omega, **_simulationprint_report(baseline_result)}
        lines += _simulation_lines(baseline_result.label, report['linear'])

    def draw(path):
        from ..studies.plotting import plot_maneuver
        plot_maneuver(feedforward, path, f'Maneuver from {args.depth:g} m',
                      comparison=baseline_result)
    return print_report(args, report, lines, draw)


def cmd_replan(args):
    """Fly a maneuver, switch to a new target in flight, and show the spliced command."""
    from ..studies.replan_demo import plot_replan, replan_demo, replan_sweep
    other = 'search' if args.method == 'min-time' else 'min-time'
    demos = {method: replan_demo(args.depth, args.target_depth, args.new_target,
                                 args.switch_fraction, first_share=1.0 - args.margin,
                                 method=method) for method in (args.method, other)}
    demo = demos[args.method]
    report = {'method': args.method, 'switch_time': demo.switch_time_s,
              'command_jump': demo.command_jump_mps3, 'first_t_f': demo.first.duration_s,
              'second_t_f': demo.second.duration_s, f'{other}_second_t_f':
              demos[other].second.duration_s,
              'max_abs_u': float(max(demo.first.max_abs_u, demo.second.max_abs_u))}
    lines = [f'first plan   {args.depth:g} m -> {args.target_depth:g} m, '
             f't_f {demo.first.duration_s:.1f} s',
             f'switch at    {demo.switch_time_s:.1f} s to {args.new_target:g} m, '
             f't_f {demo.second.duration_s:.1f} s ({args.method}; {other}: '
             f'{demos[other].second.duration_s:.1f} s)',
             f'u_ref step   {demo.command_jump_mps3:.3g} m/s^3 at the switch',
             f'max |u|      {report["max_abs_u"]:.6g} m/s^3']
    sweep = None
    if args.plot or args.sweep:
        sweep = replan_sweep(args.depth, args.target_depth, args.new_target,
                             first_share=1.0 - args.margin)
        report['sweep'] = sweep
        lines.append('switch s   bound s   8-term s (ratio)      min-time s (ratio)')
        lines += [f'{r["switch_s"]:8.1f}  {r["bound_s"]:8.1f}  ' + '  '.join(
            '       -  (   -  )' if r[f'{m}_s'] is None else
            f'{r[f"{m}_s"]:8.1f}  ({r[f"{m}_ratio"]:6.3f})' for m in ('search', 'min_time'))
            for r in sweep]
    return print_report(args, report, lines, lambda path: plot_replan(
        demo, path, title=f'{args.depth:g} m -> {args.new_target:g} m in flight: replan '
                          f'{args.method} (and {other})', sweep=sweep, compare=demos[other]))


def cmd_bound(args):
    """Print the time-optimal (bang-bang) bound for a maneuver."""
    from ..core.min_time import time_optimal_bound
    bound = time_optimal_bound(_request(args))
    report = {'bound_t_f': bound.total_time_s, 'switch_times': list(bound.switch_times_s),
              'u_levels': list(bound.u_levels)}
    lines = [f'time-optimal bound  {bound.total_time_s:.3f} s',
             'switches at        ' + ', '.join(f'{t:.3f} s' for t in bound.switch_times_s),
             'u levels           ' + ', '.join(f'{u:+.3g}' for u in bound.u_levels)
             + ' m/s^3']
    return print_report(args, report, lines)


def cmd_compare(args):
    """Compare the paper, the exponential optimum, min-time and the bound (issue table)."""
    from ..studies.planner_comparison import (compare_planners, format_comparison,
                                              plot_u_profiles, rate_limit_sweep)
    rows = compare_planners(tuple(args.depths), rate_limit_per_s=args.rate_limit)
    sweep = rate_limit_sweep(args.depths[0], tuple(args.sweep))
    report = {'rows': rows, 'rate_limit_sweep': sweep}
    lines = [format_comparison(rows), '',
             f'min-time gap to the bound at {args.depths[0]:g} m against the rate limit:']
    lines += [f'  |du/dt| <= {r["rate_per_s"]:.3g} m/s^4: {r["min_time_s"]:.2f} s, '
              f'gap {r["gap_s"]:.2f} s, ratio {r["ratio"]:.5f}' for r in sweep]
    return print_report(args, report, lines, lambda path: plot_u_profiles(
        args.depths[0], path, rate_limit_per_s=args.rate_limit))


def build_parser():
    """Build the ``subdive`` argument parser with all its subcommands."""
    parser = OneLineParser(prog='subdive', description=DESCRIPTION)
    parser.add_argument('--version', action='version', version=f'subdive {__version__}')
    commands = parser.add_subparsers(dest='command', required=True, parser_class=OneLineParser)

    plan = commands.add_parser('plan', help='plan a maneuver (fitted laws, search, min-time)')
    _add_request_arguments(plan)
    plan.add_argument('--method', choices=('fitted', 'search', 'min-time'), default='fitted')
    plan.add_argument('--laws', help='fitted-laws YAML (default: config/fitted_laws.yaml)')
    plan.add_argument('--plot', metavar='FILE.png',
                      help='draw the planned depth, velocity, acceleration and u')
    plan.set_defaults(handler=cmd_plan)

    search = commands.add_parser('search', help="direct search of the paper's exponential "
                                                'family for the minimum t_f')
    _add_request_arguments(search)
    search.add_argument('--paper-grid', action='store_true',
                        help="also run the paper's two-loop grid search and compare (slow)")
    search.set_defaults(handler=cmd_search)

    fit = commands.add_parser('fit', help='fit the power laws t_f(h0), k(h0) to searches')
    fit.add_argument('--depths', type=depth_arg, nargs='+',
                     default=[float(h) for h in range(100, 1001, 100)],
                     help='start depths to search [m] (default 100 200 ... 1000)')
    fit.add_argument('--write', nargs='?', const='', default=None, metavar='PATH',
                     help='write the laws (default path: config/fitted_laws.yaml)')
    fit.add_argument('--json', action='store_true', help='print one JSON object')
    fit.set_defaults(handler=cmd_fit)

    simulate = commands.add_parser('simulate', help='simulate a maneuver offline (Fig. 3, 4)')
    _add_request_arguments(simulate)
    simulate.add_argument('--method', choices=('fitted', 'search', 'min-time'),
                          default='fitted', help='how the feedforward is planned')
    simulate.add_argument('--rate', type=rate_hz_arg, default=10.0,
                          help='controller rate [Hz]; 0 = continuous input (default 10)')
    simulate.add_argument('--hold', choices=('mean', 'sample'), default='mean',
                          help='command held over a period: its mean (default) or u_ref(t_k)')
    simulate.add_argument('--linear', action='store_true',
                          help='also fly the linear state-feedback baseline (Fig. 4)')
    simulate.add_argument('--omega', type=positive_arg, default=None,
                          help='baseline triple pole [1/s] (default: peak |u| = u_max)')
    simulate.add_argument('--unsaturated', action='store_true',
                          help='do not clip the baseline at u_max')
    simulate.add_argument('--linear-duration', type=positive_arg, default=4000.0,
                          help='baseline simulation length [s] (default 4000)')
    simulate.add_argument('--plot', metavar='FILE.png', help='draw depth, velocity, '
                                                             'acceleration and u against time')
    simulate.set_defaults(handler=cmd_simulate)

    from .study_commands import add_montecarlo_arguments
    add_montecarlo_arguments(commands.add_parser('montecarlo',
                                                 help="the paper's Monte Carlo (Table 1)"))

    replan = commands.add_parser('replan', help='switch to a new target in flight, keeping '
                                                'u_ref continuous')
    replan.add_argument('--depth', type=depth_arg, default=300.0, help='start depth [m]')
    replan.add_argument('--target-depth', type=target_depth_arg, default=0.0,
                        help='first target [m]')
    replan.add_argument('--new-target', type=target_depth_arg, default=150.0,
                        help='the target sent in flight [m]')
    replan.add_argument('--switch-fraction', type=fraction_arg, default=0.4,
                        help='when the new target arrives, as a share of the first t_f')
    replan.add_argument('--margin', type=fraction_arg, default=0.2,
                        help='share of u_max the first plan leaves unused')
    replan.add_argument('--method', choices=('search', 'min-time'), default='min-time',
                        help='family of the replan (the other is drawn beside it): the 8-term '
                             'exponential (search) or min-time (default)')
    replan.add_argument('--sweep', action='store_true',
                        help='also replan at 24 switch times and print t_f / bound for both')
    replan.add_argument('--plot', metavar='FILE.png', help='depth, velocity, acceleration, u, '
                                                           'and t_f / bound over switch times')
    replan.add_argument('--json', action='store_true', help='print one JSON object')
    replan.set_defaults(handler=cmd_replan)

    from .mission_command import add_mission_arguments
    add_mission_arguments(commands.add_parser(
        'mission', help='fly a maneuver in the ROS 2 pipeline: plant, controller, planner '
                        'and recorder as separate processes'))

    from .bag_command import add_bag_arguments
    add_bag_arguments(commands.add_parser(
        'bag', help='bag tools: reindex a bag cut off by a crash, info, plot'))

    bound = commands.add_parser('bound', help='the time-optimal (bang-bang) bound: no '
                                              'command within u_max surfaces faster')
    _add_request_arguments(bound)
    bound.set_defaults(handler=cmd_bound)

    compare = commands.add_parser('compare', help='paper vs exponential optimum vs min-time '
                                                  'vs the bound, and the u(t) figure')
    compare.add_argument('--depths', type=depth_arg, nargs='+',
                         default=[100.0, 200.0, 500.0, 1000.0],
                         help='start depths [m]; the first is plotted and swept')
    compare.add_argument('--rate-limit', type=positive_arg, default=2.5e-6,
                         help='min-time |du/dt| limit [m/s^4] (default 2.5e-6)')
    compare.add_argument('--sweep', type=positive_arg, nargs='+',
                         default=[2.5e-6, 5e-6, 1e-5, 5e-5],
                         help='rate limits for the gap sweep [m/s^4]')
    compare.add_argument('--plot', metavar='FILE.png', help='u(t) of the three planners')
    compare.add_argument('--json', action='store_true', help='print one JSON object')
    compare.set_defaults(handler=cmd_compare)
    return parser


def _exit_on_sigterm(signum, frame):
    """
    End ``subdive`` on SIGTERM as on Ctrl-C: by an exception, so that cleanup runs.

    Python's default for SIGTERM ends the process at once, ``finally`` blocks skipped:
    ``kill <pid>`` (or ``timeout``) on a ``subdive mission`` left its recorder, world and
    vehicles running, the world still flying. Raised in the main thread, ``SystemExit``
    (status 143, as a shell reports a SIGTERM) runs the ``finally`` that stops them.
    """
    raise SystemExit(128 + signum)


def main(argv=None):
    """Run ``subdive``; return its exit status (143 after a SIGTERM, all nodes stopped)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    try:
        return args.handler(args)
    except NoAdmissibleProfile as error:
        print(f'subdive {args.command}: no admissible maneuver: {error}', file=sys.stderr)
        return 1
    except (ValueError, OSError) as error:
        print(f'subdive {args.command}: error: {error}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())
