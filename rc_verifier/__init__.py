"""rc_verifier: sampling-based falsification and resolution-complete verification.

The engine lives in :mod:`rc_verifier.core` and imports nothing from ROS; the CLI,
the ROS 2 node and the replay tool are thin shells over it.
"""

__version__ = "0.1.0"
