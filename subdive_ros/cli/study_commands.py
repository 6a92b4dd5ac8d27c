"""
The ``subdive montecarlo`` command: the paper's Table 1, or a robustness campaign.

A campaign (``--robustness``) flies on every core of this machine by default
(``--workers``, ``campaign.available_cores``), or on a Dask cluster (``--scheduler``);
``--out`` writes its runs as the chunks come in (``campaign.RunsCsv``).
"""

import sys

from .arguments import (depth_arg, fraction_arg, non_negative_arg, positive_arg,
                        run_count_arg, run_index_arg, worker_count_arg)
from .reports import print_report


def add_montecarlo_arguments(montecarlo):
    """Add the ``subdive montecarlo`` options to ``montecarlo`` and set its handler."""
    montecarlo.add_argument('--runs', type=run_count_arg, default=1000, help='number of runs')
    montecarlo.add_argument('--seed', type=int, default=0, help='random seed')
    montecarlo.add_argument('--min-depth', type=depth_arg, default=100.0, help='[m]')
    montecarlo.add_argument('--max-depth', type=depth_arg, default=1000.0, help='[m]')
    montecarlo.add_argument('--method', choices=('fitted', 'search', 'min-time'),
                            default='fitted')
    montecarlo.add_argument('--rate', type=positive_arg, default=10.0,
                            help='controller rate [Hz] (default 10)')
    montecarlo.add_argument('--plot', metavar='FILE.png', help='draw all runs overlaid')
    montecarlo.add_argument('--engine', choices=('compiled', 'batch', 'loop'), default=None,
                            help='compiled: numba, one run at a time (the default of '
                                 '--robustness); batch: all runs as numpy arrays (the '
                                 'default of Table 1); loop: one run after another, the '
                                 'reference (a --plot of Table 1 uses it)')
    robust = montecarlo.add_argument_group(
        'robustness', 'open and closed loop side by side under dispersions (defaults: the '
                      'target scenario, 200 runs advised)')
    robust.add_argument('--robustness', action='store_true',
                        help='run the robustness study instead of the nominal one')
    robust.add_argument('--velocity-spread', type=non_negative_arg, default=0.05,
                        help='start velocity uniform in +-this [m/s]')
    robust.add_argument('--damping-spread', type=fraction_arg, default=0.2,
                        help="plant's a uniform in a (1 +- this)")
    robust.add_argument('--gauge-noise', type=non_negative_arg, default=0.05,
                        help='depth gauge noise std [m]')
    robust.add_argument('--disturbance', type=fraction_arg, default=0.1,
                        help='constant disturbance, share of u_max (random sign)')
    robust.add_argument('--margin', type=fraction_arg, default=None,
                        help='share of u_max the closed-loop plan leaves to feedback '
                             "(default: the controller's, 0.55)")
    robust.add_argument('--chunk-runs', type=run_count_arg, default=2000,
                        help='runs flown together at most (fewer when the workers need '
                             'more chunks; memory: about 0.1 MB a run with --engine batch)')
    robust.add_argument('--workers', type=worker_count_arg, default=None,
                        help='processes of this machine that fly the chunks (default: '
                             'one a core; 1: this process alone)')
    robust.add_argument('--scheduler', metavar='ADDRESS', default=None,
                        help='fly the chunks on an existing Dask cluster, e.g. '
                             'tcp://10.0.0.5:8786')
    robust.add_argument('--scheduler-timeout', type=positive_arg, default=10.0,
                        help='give up connecting to --scheduler after this long [s]')
    robust.add_argument('--out', metavar='RUNS.csv', default=None,
                        help="save every run's draws and outcomes, one row a run, "
                             'written as the chunks come in')
    robust.add_argument('--replay', type=run_index_arg, default=None, metavar='RUN',
                        help='fly run RUN of the campaign (same --seed and dispersions) '
                             'again and report it; --plot draws it')
    robust.add_argument('--replay-from', metavar='RUNS.csv', default=None,
                        help='with --replay: check the run against this --out file')
    montecarlo.add_argument('--json', action='store_true', help='print one JSON object')
    montecarlo.set_defaults(handler=cmd_montecarlo)


def cmd_montecarlo(args):
    """Run the Monte Carlo of the paper's section 6 (Table 1, Fig. 6), or the robustness one."""
    from ..studies.monte_carlo import PAPER_TABLE_1, run_monte_carlo
    if args.min_depth >= args.max_depth:
        raise ValueError(f'--min-depth {args.min_depth:g} must be below '
                         f'--max-depth {args.max_depth:g}')
    if args.robustness or args.replay is not None:
        return _robustness(args)
    for flag in ('workers', 'scheduler', 'out'):
        if getattr(args, flag) is not None:
            raise ValueError(f'--{flag} is for --robustness campaigns')
    if args.engine == 'compiled':
        raise ValueError('--engine compiled is for --robustness campaigns')
    engine = 'loop' if args.plot or args.method != 'fitted' else args.engine or 'batch'
    result = run_monte_carlo(args.runs, (args.min_depth, args.max_depth), args.seed,
                             args.method, 1.0 / args.rate, keep_histories=bool(args.plot),
                             engine=engine)
    report = result.to_dict()
    report['engine'] = engine
    lines = [f'{report["runs"]} runs, h0 uniform in [{args.min_depth:g}, {args.max_depth:g}] m, '
             f'seed {args.seed}, planned by {", ".join(report["methods"])}, '
             f'{report["wall_time_s"]:.2f} s ({engine} engine)',
             'final error             mean          min           max           '
             '(paper mean)']
    for name, unit in (('depth_error_m', 'm'), ('velocity_error_mps', 'm/s'),
                       ('acceleration_error_mps2', 'm/s^2')):
        stats = report[name]
        lines.append(f'{name.split("_")[0]:>12} {unit:<6}  {stats["mean"]: .4e}  '
                     f'{stats["min"]: .4e}  {stats["max"]: .4e}  '
                     f'({PAPER_TABLE_1[name]["mean"]:.4g})')
    lines += [f'maneuver length   {report["duration_s"]["min"]:.1f} .. '
              f'{report["duration_s"]["max"]:.1f} s',
              f'max |u|           {report["max_abs_u_mps3"]:.6g} m/s^3, runs over u_max: '
              f'{report["runs_over_u_max"]}']

    def draw(path):
        from ..studies.plotting import plot_monte_carlo
        plot_monte_carlo(result, path)
    return print_report(args, report, lines, draw)


def _robustness(args):
    """Fly open and closed loop side by side under dispersions (``robustness``, ``campaign``)."""
    from ..studies.robustness import (Dispersions, format_robustness_table, plot_robustness,
                                      robustness_to_dict, RobustnessConfig)
    dispersions = Dispersions(
        depth_range_m=(args.min_depth, args.max_depth),
        start_velocity_mps=args.velocity_spread, damping_fraction=args.damping_spread,
        gauge_noise_std_m=args.gauge_noise, constant_disturbance_fraction=args.disturbance)
    engine = args.engine or 'compiled'
    config = RobustnessConfig(n_runs=args.runs, seed=args.seed,
                              control_period_s=1.0 / args.rate,
                              margin=RobustnessConfig.margin if args.margin is None
                              else args.margin,
                              dispersions=dispersions, keep_histories=bool(args.plot),
                              batch_size=args.chunk_runs, engine=engine)
    if args.replay is not None:
        return _replay(args, config)
    from .campaign_runner import run_campaign, where
    result = run_campaign(config, args.workers, args.scheduler, args.scheduler_timeout,
                          show_progress=not args.json and sys.stderr.isatty(), out=args.out)
    report = robustness_to_dict(result)
    report.update({'engine': engine, 'searched_runs': result.searched_runs,
                   'reflown_runs': result.reflown_runs,
                   'where': where(args.workers, args.scheduler)})
    lines = [format_robustness_table(result),
             f'{engine} engine, {report["where"]}, {result.wall_time_s:.1f} s']
    if args.out:
        report['out'] = args.out
        lines.append(f'runs written to {args.out}')
    return print_report(args, report, lines, lambda path: plot_robustness(result, path))


def _replay(args, config):
    """Fly one run of a robustness campaign again (``--replay RUN``) and plot it."""
    from ..studies.campaign import read_run_row, replay_run
    from ..studies.robustness import format_robustness_table, plot_robustness
    result = replay_run(config, args.replay)
    report = {'run': args.replay, 'seed': args.seed,
              'start_depth_m': float(result.start_states[0, 0]),
              'start_velocity_mps': float(result.start_states[1, 0]),
              'plant_damping_per_s': float(result.plant_damping_per_s[0]),
              'constant_disturbance_mps3': float(result.constant_disturbance_mps3[0]),
              'closed_loop_final_depth_m': float(result.closed_loop.final_depths_m[0]),
              'open_loop_final_depth_m': float(result.open_loop.final_depths_m[0])}
    if args.replay_from:
        row = read_run_row(args.replay_from, args.replay)
        drawn = (report['start_depth_m'], report['start_velocity_mps'],
                 report['plant_damping_per_s'], report['constant_disturbance_mps3'])
        saved = tuple(float(row[name]) for name in ('start_depth_m', 'start_velocity_mps',
                                                    'plant_damping_per_s',
                                                    'constant_disturbance_mps3'))
        if int(row['seed']) != args.seed or saved != drawn:
            raise ValueError(f'run {args.replay} of {args.replay_from} was drawn with other '
                             "settings (seed or dispersions): give the campaign's flags")
        report['from'] = args.replay_from
    lines = [f'run {args.replay} of seed {args.seed} flown again',
             format_robustness_table(result)]
    return print_report(args, report, lines,
                        lambda path: plot_robustness(result, path, f'Run {args.replay}'))
