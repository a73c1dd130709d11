"""``flm replay BAG``: publish a recorded bag again with its original timing (see flm_tools.replay)."""

from __future__ import annotations

import sys
from pathlib import Path

from flm_core.errors import FlmUsageError

HELP = 'replay a recorded MCAP bag onto the ROS graph with its original timing and /clock'


def add_arguments(parser) -> None:
    """Add the ``flm replay`` options."""
    parser.add_argument('bag', type=Path, metavar='BAG', help='the MCAP bag')
    parser.add_argument('--rate', type=float, default=1.0, metavar='F',
                        help='speed factor in [0.001, 1000] (default 1: the recorded pace)')
    parser.add_argument('--loop', action='store_true', help='start over at the end, until Ctrl-C')
    parser.add_argument('--topics', nargs='+', default=None, metavar='T',
                        help='replay only these topics (/clock is added if recorded)')
    parser.add_argument('--start', type=float, default=0.0, metavar='S',
                        help='skip the first S seconds of the bag')
    parser.add_argument('--force', action='store_true',
                        help='replay even onto a live graph (a plant_node or another /clock '
                             'publisher on this ROS_DOMAIN_ID); refused by default')
    parser.add_argument('--delay', type=float, default=0.0, metavar='S',
                        help='wait S seconds before the first message (subscribers match meanwhile)')


def run(args) -> int:
    """Run ``flm replay``."""
    from flm_ros_common.startup import check_domain_id
    from flm_tools.replay import parameter_range, plan_replay, run_replay, schedule

    # The replay node's own ranges: the command line refuses what the node would.
    for option, name, unit in (('--rate', 'rate', ''), ('--start', 'start', ' s'),
                               ('--delay', 'delay', ' s')):
        low, high = parameter_range(name)
        value = getattr(args, name)
        if not low <= value <= high:
            raise FlmUsageError(f'{option} {value!r} must be in [{low:g}, {high:g}]{unit}')
    check_domain_id()
    # Read and check the bag before touching ROS: a bad bag is a one-line error, nothing started.
    plan = plan_replay(args.bag, args.topics, args.start)
    schedule(plan.offsets, args.rate)

    def announce(plan) -> None:
        # Called once the graph is checked: a refusal onto a live graph is the only line.
        if plan.warning:
            print(f'flm replay: warning: {plan.warning}', file=sys.stderr)
        print(f'flm replay: {len(plan.messages)} messages on {", ".join(plan.topics)} '
              f'({plan.duration:.3f} s at rate {args.rate:g}{", looping" if args.loop else ""})',
              file=sys.stderr)

    return run_replay(plan=plan, announce=announce, bag=str(args.bag), rate=float(args.rate),
                      loop=bool(args.loop), start=float(args.start), delay=float(args.delay),
                      force=bool(args.force))
