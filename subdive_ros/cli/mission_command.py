"""The ``subdive mission`` command: its options and its handler."""

import json
import sys

from .arguments import depth_arg, domain_id_arg, positive_arg, real_time_factor_arg
from ..control.depth_sources import SOURCES
from ..core.plan import METHODS
from ..mission import (DEFAULT_REAL_TIME_FACTOR, DEFAULT_TIMEOUT_S, MAX_FLEET, MissionError,
                       run_fleet, run_mission)
from ..mission.fleet import DEFAULT_VEHICLE_PROCESS, VEHICLE_PROCESSES


def add_mission_arguments(parser):
    """Add the ``subdive mission`` options to ``parser`` and set its handler."""
    parser.add_argument('--depth', type=depth_arg, nargs='+', default=[100.0],
                        help='start depth [m, positive down], (0, 11000] (default 100); '
                        f'several: one vehicle each in one world (at most {MAX_FLEET})')
    parser.add_argument('--namespace', nargs='+', metavar='NS', default=None,
                        help='namespaces of the vehicles, one per depth (default sub1 .. subN)')
    parser.add_argument('--vehicle-process', choices=VEHICLE_PROCESSES, default=None,
                        help="a fleet vehicle's planner and controller: combined (one "
                        '`vehicle` process, one executor) or separate (two processes); '
                        f'default {DEFAULT_VEHICLE_PROCESS}; with one depth, flies it as a '
                        'fleet of one')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    parser.add_argument('--bag', metavar='DIR', default=None,
                        help='keep the rosbag2 (MCAP) bag in DIR (must not exist)')
    parser.add_argument('--plot', metavar='FILE.png', default=None,
                        help='plot depth, velocity, acceleration and u from the bag')
    parser.add_argument('--rtf', type=real_time_factor_arg,
                        default=DEFAULT_REAL_TIME_FACTOR,
                        help='real-time factor of the simulated plant (0: unpaced; '
                        f'default {DEFAULT_REAL_TIME_FACTOR:g})')
    parser.add_argument('--wall-clock', action='store_true',
                        help='fly in real time on the wall clock, as on a vehicle '
                        '(use_sim_time false, the plant on its own timer); one vehicle')
    parser.add_argument('--method', choices=METHODS, default='fitted',
                        help='planning method (default fitted)')
    parser.add_argument('--depth-source', choices=SOURCES, default='depth',
                        help='where controller and planner read the depth: depth '
                        '(std_msgs/Float64), pressure (sensor_msgs/FluidPressure) or odometry '
                        '(nav_msgs/Odometry), all published by the plant (default depth)')
    parser.add_argument('--domain-id', type=domain_id_arg, default=None,
                        help='ROS_DOMAIN_ID of the mission (default: $ROS_DOMAIN_ID, else '
                        'one from the pid)')
    parser.add_argument('--timeout', type=positive_arg, default=DEFAULT_TIMEOUT_S,
                        help=f'wall-time bound [s] (default {DEFAULT_TIMEOUT_S:g})')
    parser.set_defaults(handler=mission_command)
    return parser


def mission_command(args):
    """Run ``subdive mission``: print the summary (or JSON); return the exit status."""
    options = {'bag_dir': args.bag, 'plot_path': args.plot, 'real_time_factor': args.rtf,
               'domain_id': args.domain_id, 'method': args.method, 'timeout_s': args.timeout,
               'depth_source': args.depth_source}
    try:  # a ValueError or OSError is the CLI's to report (exit 2), as for every command
        if len(args.depth) == 1 and args.namespace is None and args.vehicle_process is None:
            summary = run_mission(args.depth[0], wall_clock=args.wall_clock, **options)
        elif args.wall_clock:
            raise ValueError('--wall-clock flies one vehicle: a fleet shares a simulated '
                             'clock')
        else:
            summary = run_fleet(args.depth, namespaces=args.namespace,
                                vehicle_process=args.vehicle_process or DEFAULT_VEHICLE_PROCESS,
                                **options)
    except MissionError as error:
        print(f'subdive mission: failed: {error}', file=sys.stderr)
        return 1
    print(json.dumps(summary.to_dict()) if args.json else summary.report())
    return 0
