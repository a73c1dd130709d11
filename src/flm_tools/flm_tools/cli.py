"""The ``flm`` command: simulation, tables, analysis, replay, parameters, runs and tuning.

Each subcommand is a module with ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int``, registered as an entry point of the group ``flm.commands`` by the package
that owns it, as ros2cli finds its verbs: :mod:`flm_tools.commands` registers the offline and
bag tools, ``flm_bringup`` the commands that start the system (``run``, ``table``). A module is
imported only when its command runs, so ``flm sim`` never loads rclpy. Errors the user can fix
(:class:`~flm_core.errors.FlmError`) are printed as one line on stderr with exit code 2.
"""

from __future__ import annotations

import argparse
import os
import sys
from importlib.metadata import entry_points

from flm_core.errors import FlmError, ReportedInterrupt
from flm_ros_common.ament_prefix import use_installed_prefix

__all__ = ['COMMAND_GROUP', 'INTERRUPTED', 'build_parser', 'commands', 'main']

#: Entry-point group the packages register their subcommands under.
COMMAND_GROUP = 'flm.commands'

#: Exit status of an interrupted command (SIGINT or SIGTERM), as a shell reports 128 + SIGINT.
INTERRUPTED = 130

#: Order of the subcommands in ``flm --help`` (others follow, sorted).
_ORDER = ('sim', 'table', 'sweep', 'tune', 'modes', 'analyze', 'replay', 'run', 'param')


def commands() -> dict:
    """Subcommand name -> its entry point, in help order."""
    found = {ep.name: ep for ep in entry_points(group=COMMAND_GROUP)}
    ranked = sorted(found, key=lambda name: (_ORDER.index(name) if name in _ORDER else len(_ORDER), name))
    return {name: found[name] for name in ranked}


def build_parser(only: str | None = None, available: dict | None = None) -> argparse.ArgumentParser:
    """Build the argument parser; with ``only`` load just that subcommand's module."""
    available = commands() if available is None else available
    parser = argparse.ArgumentParser(prog='flm', description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest='command', required=True, metavar='COMMAND')
    for name, entry in available.items():
        if only is not None and name != only:
            sub.add_parser(name, add_help=False)
            continue
        module = entry.load()
        command = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(command)
        command.set_defaults(_module=module)
    return parser


def _quiet_half_built_loggers(unraisable) -> None:
    """``sys.unraisablehook``: say nothing of a half-built rclpy logger, pass on the rest.

    A command that starts a rig takes Ctrl-C as :class:`KeyboardInterrupt` wherever the
    interpreter is. Landing inside ``RcutilsLogger.__init__`` (rclpy 7.1, Jazzy) before it sets
    ``logger_sublogger_namepair``, it leaves an object whose ``__del__`` raises AttributeError:
    "Exception ignored in ..." and a traceback after the command's own one-line report (seen
    once in the suite's `flm table --ros` Ctrl-C test, 2026-12-24).
    """
    if (isinstance(unraisable.exc_value, AttributeError)
            and getattr(unraisable.exc_value, 'name', None) == 'logger_sublogger_namepair'
            and getattr(unraisable.object, '__qualname__', '') == 'RcutilsLogger.__del__'):
        return
    sys.__unraisablehook__(unraisable)


def main(argv=None) -> int:
    """Entry point of the ``flm`` console script."""
    sys.unraisablehook = _quiet_half_built_loggers
    # One BLAS thread: the 14 x 14 matrix exponentials here take ~40x longer with OpenBLAS's thread
    # pool on a loaded 2-core machine, for bit-identical results (measured in bench/). This process
    # is the command line's own, and numpy is not loaded yet: the subcommand modules load it.
    os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
    # The ament index of this install, set or not by the caller: the subcommands and the nodes
    # `flm run` starts (which inherit it) read config files and message definitions from it.
    use_installed_prefix()
    argv = list(sys.argv[1:] if argv is None else argv)
    available = commands()
    only = argv[0] if argv and argv[0] in available else None
    args = build_parser(only, available).parse_args(argv)
    try:
        return int(args._module.run(args) or 0)
    except FlmError as error:
        print(f'flm {args.command}: error: {error}', file=sys.stderr)
        return 2
    except KeyboardInterrupt as interrupt:
        if not isinstance(interrupt, ReportedInterrupt):
            print(f'flm {args.command}: interrupted', file=sys.stderr)
        return INTERRUPTED
    except BrokenPipeError:
        # `flm table | head`: the reader left; say nothing more and exit as a pipe writer should.
        sys.stderr.close()
        return 141


if __name__ == '__main__':
    sys.exit(main())
