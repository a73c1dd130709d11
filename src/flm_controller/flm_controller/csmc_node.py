"""``csmc_node``: the conventional sliding-mode controller (eq 23) on the ROS graph."""

from __future__ import annotations

from flm_controller.smc_node import SmcNode
from flm_ros_common.executor import run_node

__all__ = ['CsmcNode', 'main']


class CsmcNode(SmcNode):
    """C-SMC: ``s = e_dot + lambda e``; see :class:`flm_core.laws.ConventionalSmc`."""

    kind = 'csmc'
    executable = 'csmc_node'


def main(args=None) -> None:
    """Run ``csmc_node`` until shut down."""
    run_node(CsmcNode, args)


if __name__ == '__main__':
    main()
