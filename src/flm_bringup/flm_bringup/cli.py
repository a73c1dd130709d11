"""The ``flm`` command: simulation, tables, analysis, replay, parameters and runs.

Each subcommand lives in :mod:`flm_bringup.commands` as a module with ``HELP`` (one line),
``add_arguments(parser)`` and ``run(args) -> int``; it is imported only when used, so
``flm sim`` never loads rclpy. Errors the user can fix are printed as one line on stderr with exit
code 2 (:class:`FlmUsageError` and :class:`~flm_plant.parameters.FlmParameterError`).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# One BLAS thread: the 14 x 14 matrix exponentials here take ~40x longer with OpenBLAS's thread pool
# on a loaded 2-core machine, for bit-identical results (measured in bench/). Set before numpy loads.
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

from flm_plant.parameters import FlmParameterError

__all__ = ['FlmUsageError', 'SUBCOMMANDS', 'main']

#: subcommand name -> module in flm_bringup.commands
SUBCOMMANDS = {
    'sim': 'sim',
    'table': 'table',
    'sweep': 'sweep',
    'analyze': 'analyze',
    'replay': 'replay',
    'run': 'run',
    'param': 'param',
}


class FlmUsageError(Exception):
    """A mistake in how the command was called or in its input files (exit code 2)."""


def _load(name: str):
    return importlib.import_module(f'flm_bringup.commands.{SUBCOMMANDS[name]}')


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """Build the argument parser; with ``only`` load just that subcommand's module."""
    parser = argparse.ArgumentParser(prog='flm', description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest='command', required=True, metavar='COMMAND')
    for name in SUBCOMMANDS:
        if only is not None and name != only:
            sub.add_parser(name, add_help=False)
            continue
        try:
            module = _load(name)
        except ModuleNotFoundError as error:
            if error.name != f'flm_bringup.commands.{SUBCOMMANDS[name]}':
                raise
            continue
        command = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(command)
        command.set_defaults(_module=module)
    return parser


def main(argv=None) -> int:
    """Entry point of the ``flm`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    only = argv[0] if argv and argv[0] in SUBCOMMANDS else None
    args = build_parser(only).parse_args(argv)
    try:
        return int(args._module.run(args) or 0)
    except (FlmUsageError, FlmParameterError) as error:
        print(f'flm {args.command}: error: {error}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f'flm {args.command}: interrupted', file=sys.stderr)
        return 130
    except BrokenPipeError:
        # `flm table | head`: the reader left; say nothing more and exit as a pipe writer should.
        sys.stderr.close()
        return 141


if __name__ == '__main__':
    # Run as `python -m flm_bringup.cli`: use the importable module so that its exception classes
    # are the ones the subcommands raise.
    from flm_bringup.cli import main as _main

    sys.exit(_main())
