"""The Jazzy ``main`` shape shared by every flm executable.

rclpy 7.1's experimental C++ ``EventsExecutor`` was tried for speed and rejected: on these wheels its
``spin()`` ignores SIGINT and the process hangs at exit (seen 2026-12-14), so every node spins the
classic ``SingleThreadedExecutor``.
"""

from __future__ import annotations

import sys

import rclpy
from rclpy.executors import ExternalShutdownException

from flm_plant.parameters import FlmParameterError

__all__ = ['run_node']


def run_node(node_class, args=None) -> None:
    """Initialise rclpy, build ``node_class()``, spin it until shutdown, then clean up.

    A :class:`FlmParameterError` while building the node (a bad ``-p`` value) is printed as one
    line on stderr and exits with code 2.
    """
    rclpy.init(args=args)
    node = None
    try:
        node = node_class()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except FlmParameterError as error:
        print(f'{getattr(node_class, "executable", node_class.__name__)}: error: {error}',
              file=sys.stderr)
        raise SystemExit(2) from None
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
