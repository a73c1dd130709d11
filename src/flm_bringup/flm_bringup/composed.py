r"""``composed_loop``: plant_node and a controller node (and optionally observer_node) in one process.

    ros2 run flm_bringup composed_loop --controller ismc --ros-args \\
        --params-file plant_node.yaml --params-file ismc_node.yaml

The in-process composition of the closed loop, the option beside the separate executables when the
loop's rate matters more than process isolation: the same node classes, names, topics, services and
parameters (``ros2 param set /ismc_node switching_gain 8.0`` works the same), spun by one
:class:`flm_ros_common.executor.HotPathExecutor`. Messages still go through the middleware (rclpy has
no intra-process delivery), but within one process Fast DDS hands them over without a wake-up of
another process; a lockstep run is bit for bit the two-process run and the offline simulation.

Parameters go to the nodes as usual: ``-p name:=value`` reaches every node that declares ``name``
(the plant and the controller both declare the physical model: the plant's true parameters and the
controller's nominal model), so give per-node values in a params file keyed by node name, as
``config/*.yaml`` are.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from rclpy.utilities import remove_ros_args

from flm_bringup.system import CONTROLLERS, NODES
from flm_controller.smc_node import SmcNode
from flm_plant.plant_node import PlantNode
from flm_ros_common.executor import run_nodes

__all__ = ['CONTROLLER_NODES', 'controller_node_class', 'main']


def controller_node_class(kind: str) -> type[SmcNode]:
    """The node class of law ``kind``: the :class:`SmcNode` of kind ``kind`` in the module the
    system definition names for ``<kind>_node``.
    """
    module = importlib.import_module(NODES[f'{kind}_node'].module)
    return next(value for value in vars(module).values()
                if isinstance(value, type) and issubclass(value, SmcNode) and value.kind == kind)


#: Controller node classes by the name ``--controller`` takes, one per law of the registry.
CONTROLLER_NODES = {kind: controller_node_class(kind) for kind in CONTROLLERS}


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='composed_loop',
        description='plant_node and a controller node in one process, on one executor '
                    '(ROS arguments after --ros-args, as for the separate executables)')
    parser.add_argument('--controller', choices=sorted(CONTROLLER_NODES), default='ismc',
                        help='controller node to compose with the plant (default: ismc)')
    parser.add_argument('--observer', action='store_true',
                        help='also compose observer_node (point the controller at its estimate '
                             'with -p state_topic:=flm/observer/joint_states)')
    return parser


def main(args=None) -> None:
    """Run the composed loop until shut down."""
    argv = list(sys.argv if args is None else args)
    options = _parser().parse_args(remove_ros_args(argv)[1:])
    factories = [PlantNode]
    if options.observer:
        # Imported only with --observer: its module brings scipy.linalg, 0.45 s of the 0.8 s this
        # process took to import before it could start the plant (2026-12-24).
        factories.append(importlib.import_module(NODES['observer_node'].module).ObserverNode)
    factories.append(CONTROLLER_NODES[options.controller])
    run_nodes(factories, argv, 'composed_loop')


if __name__ == '__main__':
    main()
