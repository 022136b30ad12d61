"""ROS 2 shell around the engine: the verifier node, its worker process, message conversion and the MCAP run log.

This package's ``__init__`` imports nothing: the worker process (``rc_verifier.ros.worker``) is
started with 'spawn' and must load without rclpy, so only ``node`` (and the tests) import ROS.
"""
