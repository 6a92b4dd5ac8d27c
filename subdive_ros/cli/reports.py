"""How a ``subdive`` subcommand prints its report: one JSON object, or lines of text."""

import json


def print_report(args, report, lines, draw=None):
    """
    Print the report (one JSON object with ``--json``, else its lines); return status 0.

    With ``draw`` and ``--plot FILE``, first ``draw(FILE)``, and say in the report where.
    """
    if draw is not None and args.plot:
        draw(args.plot)
        report['plot'] = args.plot
        lines.append(f'plot written to {args.plot}')
    print(json.dumps(report) if args.json else '\n'.join(lines))
    return 0
