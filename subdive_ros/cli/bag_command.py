"""The ``subdive bag`` commands (``ros2 bag`` is not there without a ROS install)."""

import json

from ..bag import bag_info, format_info, reindex


def add_bag_arguments(parser):
    """Add ``subdive bag reindex|info|plot`` to ``parser``."""
    tools = parser.add_subparsers(dest='bag_command', required=True,
                                  parser_class=type(parser))
    repair = tools.add_parser('reindex', help='rebuild metadata.yaml and the MCAP summaries '
                                              'of a bag cut off by a crash (never destroys '
                                              'data)')
    repair.add_argument('bag', metavar='DIR', help='the bag directory')
    repair.add_argument('--json', action='store_true', help='print one JSON object')
    repair.set_defaults(handler=cmd_reindex)
    info = tools.add_parser('info', help='duration, start and end, and per topic the type, '
                                         'count and QoS (what ros2 bag info prints)')
    info.add_argument('bag', metavar='DIR', help='the bag directory')
    info.add_argument('--json', action='store_true', help='print one JSON object')
    info.set_defaults(handler=cmd_info)
    plot = tools.add_parser('plot', help='the mission plot of every vehicle in a bag')
    plot.add_argument('bag', metavar='DIR', help='the bag directory')
    plot.add_argument('--out', metavar='FILE.png', default=None,
                      help='where to write the plot (default: DIR/mission.png)')
    plot.set_defaults(handler=cmd_plot)
    return parser


def cmd_reindex(args):
    """Reindex a bag in place; print what was done to each file."""
    files = reindex(args.bag)
    if args.json:
        print(json.dumps({'bag': args.bag, 'files': [vars(f) for f in files]}))
    else:
        for f in files:
            print(f'{f.name}: {"rewritten" if f.rewritten else "complete, kept"}, '
                  f'{f.message_count} messages')
        print(f'{args.bag}: metadata.yaml rebuilt, '
              f'{sum(f.message_count for f in files)} messages')
    return 0


def cmd_info(args):
    """Print ``bag_info`` (or its JSON)."""
    info = bag_info(args.bag)
    print(json.dumps(info) if args.json else '\n'.join(format_info(info)))
    return 0


def cmd_plot(args):
    """Draw the mission plot of every vehicle (every ``.../state`` topic) of a bag."""
    from ..mission import plot_bag
    out = args.out or f'{args.bag.rstrip("/")}/mission.png'
    vehicles = plot_bag(args.bag, out)
    print(f'plot of {", ".join(vehicles)} written to {out}')
    return 0
