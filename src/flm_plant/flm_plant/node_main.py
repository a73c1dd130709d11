"""The Jazzy ``main`` shape shared by every flm executable.

rclpy 7.1's experimental C++ ``EventsExecutor`` was tried for speed and rejected: on these wheels its
``spin()`` ignores SIGINT and the process hangs at exit (seen 2026-12-14), so every node spins the
classic ``SingleThreadedExecutor``.
"""

from __future__ import annotations

import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

from flm_plant.parameters import FlmParameterError

__all__ = ['run_node', 'hot_path', 'hot_path_subscription']

RCLError = _rclpy.RCLError


def hot_path() -> dict:
    """Keyword arguments for a publisher or subscription on the per-sample path.

    rclpy gives every publisher and subscription two QoS event handlers by default (incompatible QoS
    and type warnings); the executor re-adds each to its wait set on every spin, which costs a
    lockstep loop about a third of its time here. Our per-sample topics are matched by our own
    nodes with our own QoS, so they go without; the other topics keep the warnings.
    """
    from rclpy.event_handler import PublisherEventCallbacks

    return {'event_callbacks': PublisherEventCallbacks(use_default_callbacks=False)}


def hot_path_subscription() -> dict:
    """As :func:`hot_path`, for a subscription."""
    from rclpy.event_handler import SubscriptionEventCallbacks

    return {'event_callbacks': SubscriptionEventCallbacks(use_default_callbacks=False)}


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
    except RCLError:
        # A signal can shut the context down while the executor builds its wait set; that is a
        # normal stop ("the given context is not valid"), anything else is a real error.
        if rclpy.ok():
            raise
    except FlmParameterError as error:
        print(f'{getattr(node_class, "executable", node_class.__name__)}: error: {error}',
              file=sys.stderr)
        raise SystemExit(2) from None
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
