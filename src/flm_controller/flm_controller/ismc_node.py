"""``ismc_node``: the integral sliding-mode controller (eq 26) on the ROS graph."""

from __future__ import annotations

from flm_controller.smc_node import SmcNode
from flm_ros_common.executor import run_node

__all__ = ['IsmcNode', 'main']


class IsmcNode(SmcNode):
    """I-SMC: ``s = e_dot + 2 lambda e + lambda^2 int e``; see :class:`flm_core.laws.IntegralSmc`."""

    kind = 'ismc'
    executable = 'ismc_node'


def main(args=None) -> None:
    """Run ``ismc_node`` until shut down."""
    run_node(IsmcNode, args)


if __name__ == '__main__':
    main()
