"""``dcsmc_node``: the link-damping conventional sliding-mode controller on the ROS graph."""

from __future__ import annotations

from flm_controller.smc_node import SmcNode
from flm_ros_common.executor import run_node

__all__ = ['DcsmcNode', 'main']


class DcsmcNode(SmcNode):
    """D-CSMC: ``s = e_dot + c1 e + k_p alpha + k_v alpha_dot``; see
    :class:`flm_core.laws.DampedConventionalSmc` (``damping.*`` parameters).
    """

    kind = 'dcsmc'
    executable = 'dcsmc_node'


def main(args=None) -> None:
    """Run ``dcsmc_node`` until shut down."""
    run_node(DcsmcNode, args)


if __name__ == '__main__':
    main()
