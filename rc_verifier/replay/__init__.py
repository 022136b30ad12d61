"""Offline replay of a recorded session: rerun the engine on each input change, as the node did.

No ROS is needed (rosbags, mcap and the engine only; a test checks that rclpy is never imported),
so recorded sessions can be replayed on CI machines. The bag is any rosbag2 bag (directory with
metadata.yaml, mcap or sqlite3 storage) or a bare .mcap file such as the node's run log.

The node's semantics (``rc_verifier/ros/node.py``) are reproduced event by event, in recorded
(log-time) order:

* the configuration (a :class:`~rc_verifier.runconfig.RunConfig`: problem, ε, method and search,
  budget, controller/disturbance defaults) comes from the ``~/config`` messages (JSON, one per start
  and parameter change, read by ``RunConfig.from_json``), else from the ``rc_verifier.problem``
  metadata of the node's MCAP log, else from ``--problem``/``--eps``; a configuration that says
  ``starts_run`` starts a run; a new problem drops the inputs;
* every ControllerParams / DisturbanceBounds message counts (params_seq / bounds_seq, 1-based,
  bad ones too) and is accepted by the node's own rule (``runconfig.accept``): complete relative to
  the defaults, names it omits take the defaults, then the problem's values. A bad message is an
  ERROR row naming the field; nothing else changes.

Which runs are rerun (latest input wins, at recorded time):

* a bag with statuses (default): exactly the runs the recorded node answered with a final
  status, matched by (configuration, params_seq, bounds_seq); runs that started after the last
  recorded final status are judged by the rule below, since their answers may not be in the bag;
* without statuses: a run is skipped when the next run-starting input arrived before the
  replayed run would have finished: it is cancelled once its compute time on this machine exceeds
  the recorded gap to that input (so, unlike the rule above, this depends on the machine's speed);
* ``--all``: every run, superseded or not.

``--check`` compares every replayed verdict with the recorded final status of the same
(configuration, params_seq, bounds_seq). A truncated MCAP file (a killed recorder or node) is
replayed up to the cut; the command then says where it stopped and exits 2 even when everything
before the cut agreed: the session is incomplete, and a gate must not pass on part of it.

The same rule, for the other ways a bag can hold part of a session:

* every recorded final verdict that no replayed run answers is a difference (listed as one, with
  why: its input is not in the bag, a second final status for the same inputs, ...), so ``--check``
  passes only when every recorded verdict was reproduced;
* a replayed run matched to a recorded status must be that run: the status's problem, ε, method (mode),
  parameters and input box are compared with the replayed ones (exactly: they are the same numbers),
  so a lost configuration message or misplaced input is a difference even where the verdicts agree
  (not compared where ``--problem`` / ``--eps`` replace the recorded configuration);
* a topic the session needs that is missing (the statuses cite ControllerParams / DisturbanceBounds
  but the bag has no such topic), has another message type, or of which fewer messages could be read
  than the bag lists (:attr:`rc_verifier.bagio.BagReader.damage`: deleted rows, a type changed in
  the storage only) is refused with one line (exit 2): nothing is replayed on a damaged input.

Modules: :mod:`.model` (Config, Row, Replay), :mod:`.configs` (the configurations over the bag),
:mod:`.topics` (roles and damaged topics), :mod:`.events` (event ordering and input acceptance),
:mod:`.rule` (which runs are rerun, the comparison: the gate), :mod:`.output` (statuses, the output
bag, the tables), :mod:`.session` (``replay()``). ``python -m rc_verifier.replay BAG ...`` is
``rc-verifier replay BAG ...``.
"""

from __future__ import annotations

from rc_verifier.inputs import Inputs, effective
from rc_verifier.status_codes import RUNNING as RUNNING  # re-exported: older callers took it from here

from .configs import config_from_json, config_text, configs_from_metadata
from .model import DEFAULT_TOPICS, LABELS, NODE, SCHEMA_VERSION, TOPIC_TYPES, Config, Replay, ReplayError, Row, verify_args
from .output import default_out, format_check, format_table, status_msg, write_replay
from .session import replay
from .topics import resolve_topics

__all__ = [
    "DEFAULT_TOPICS",
    "LABELS",
    "NODE",
    "RUNNING",
    "SCHEMA_VERSION",
    "TOPIC_TYPES",
    "Config",
    "Inputs",
    "Replay",
    "ReplayError",
    "Row",
    "config_from_json",
    "config_text",
    "configs_from_metadata",
    "default_out",
    "effective",
    "format_check",
    "format_table",
    "replay",
    "resolve_topics",
    "status_msg",
    "verify_args",
    "write_replay",
]
