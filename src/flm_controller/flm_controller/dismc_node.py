"""``dismc_node``: the link-damping integral sliding-mode controller on the ROS graph."""

from __future__ import annotations

from flm_controller.smc_node import SmcNode
from flm_ros_common.executor import run_node

__all__ = ['DismcNode', 'main']


class DismcNode(SmcNode):
    """D-ISMC: ``s = e_dot + c1 e + c0 int e + k_p alpha + k_v alpha_dot``; see
    :class:`flm_core.laws.DampedIntegralSmc` (``damping.*`` parameters).
    """

    kind = 'dismc'
    executable = 'dismc_node'


def main(args=None) -> None:
    """Run ``dismc_node`` until shut down."""
    run_node(DismcNode, args)


if __name__ == '__main__':
    main()
