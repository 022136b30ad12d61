"""A tiny stand-in for a user's controller node: it holds PD gains as ROS parameters, as real controllers do.

``ros2 run rc_verifier example_controller`` (or ``python -m rc_verifier.ros.example_controller``) starts
``/lane_controller`` with parameters ``kp`` (1.0) and ``kd`` (1.2); run the verifier next to it with
``-p controller_node:=/lane_controller`` and tune it with ``ros2 param set /lane_controller kp 0.1`` (or
``scripts/set_controller_param.py`` where ros2cli is not installed): the verifier re-verifies each change.
It computes nothing; it only logs each change, so the demo shows what the verifier follows. The
environment (ROS_DOMAIN_ID, ROS_AUTOMATIC_DISCOVERY_RANGE) is used as given.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

import rclpy
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter

NODE_NAME = "lane_controller"
#: the gains and their defaults: the lane-keeping problem's parameter names, so the verifier needs no controller_map
GAINS = {"kp": 1.0, "kd": 1.2}


class ExampleController(Node):
    """Declares the gains (doubles in [-100, 100]) and logs every accepted change."""

    def __init__(self, *, context: Context | None = None, parameter_overrides: list[Parameter] | None = None) -> None:
        super().__init__(NODE_NAME, context=context, parameter_overrides=parameter_overrides)
        for name, default in GAINS.items():
            self.declare_parameter(
                name,
                default,
                ParameterDescriptor(
                    description=f"PD gain {name} of the lane-keeping controller",
                    floating_point_range=[FloatingPointRange(from_value=-100.0, to_value=100.0, step=0.0)],
                ),
            )
        self.add_on_set_parameters_callback(self._log_change)
        gains = ", ".join(f"{n}={self.get_parameter(n).value:g}" for n in GAINS)
        self.get_logger().info(f"holding {gains}; set them with ros2 param set {self.get_fully_qualified_name()} kp 0.5")

    def _log_change(self, params: list[Parameter]) -> SetParametersResult:
        self.get_logger().info("set " + ", ".join(f"{p.name}={p.value!r}" for p in params))
        return SetParametersResult(successful=True)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: spin until Ctrl-C / SIGTERM; exit 0."""
    rclpy.init(args=list(argv) if argv is not None else None)
    node: ExampleController | None = None
    try:
        node = ExampleController()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
