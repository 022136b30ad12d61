"""``ros2 param set`` through rclpy, for where ros2cli is not installed (it is not on PyPI).

    .venv/bin/python scripts/set_controller_param.py /lane_controller kp 0.1 [kd 0.1 ...]

Sets the parameters on the named node with its ``set_parameters`` service (one parameter at a time, as
``ros2 param set`` does) and prints one line per parameter. Numbers are sent as doubles ('nan' too),
'true'/'false' as booleans, anything else as a string. Uses the environment as given (ROS_DOMAIN_ID,
ROS_AUTOMATIC_DISCOVERY_RANGE). Exit 0 when every parameter was set, 1 when the node refused one,
2 for bad arguments or a node that does not answer within --timeout seconds.
"""

from __future__ import annotations

import argparse
import sys

import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient


def value_of(text: str) -> bool | float | str:
    """The value as ros2 param set would read it, except that integers are sent as doubles (gains are doubles)."""
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    try:
        return float(text)
    except ValueError:
        return text


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("node", help="fully qualified node name, e.g. /lane_controller")
    parser.add_argument("pairs", nargs="+", help="NAME VALUE [NAME VALUE ...]")
    parser.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the node's service")
    args = parser.parse_args(argv)
    if len(args.pairs) % 2:
        print("set_controller_param: give NAME VALUE pairs", file=sys.stderr)
        return 2
    params = [Parameter(name, value=value_of(text)) for name, text in zip(args.pairs[0::2], args.pairs[1::2])]
    rclpy.init()
    try:
        node = Node("set_controller_param")
        client = AsyncParameterClient(node, args.node)
        if not client.wait_for_services(timeout_sec=args.timeout):
            print(f"set_controller_param: node {args.node} not found (no parameter services within {args.timeout:g} s)", file=sys.stderr)
            return 2
        code = 0
        for param in params:  # one by one, like ros2 param set: each is one parameter event
            future = client.set_parameters([param])
            rclpy.spin_until_future_complete(node, future, timeout_sec=args.timeout)
            if not future.done() or future.result() is None:
                print(f"set_controller_param: {args.node} did not answer for {param.name}", file=sys.stderr)
                return 2
            result = future.result().results[0]
            if result.successful:
                print(f"Set parameter {param.name} = {param.value!r} on {args.node}: successful")
            else:
                print(f"Setting parameter {param.name} on {args.node} failed: {result.reason}")
                code = 1
        node.destroy_node()
        return code
    finally:
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
