"""Which topic holds which role (inputs, statuses, configuration), and the refusal of damaged or missing ones."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from rc_verifier.bagio import BagReader

from .model import DEFAULT_TOPICS, TOPIC_TYPES, ReplayError


def resolve_topics(reader: BagReader, given: Mapping[str, str | None]) -> tuple[dict[str, str | None], list[str]]:
    """Topic of each role: as given (must exist), else the node's default, else the only topic of the role's type.

    A role's topic, a default name or a topic of a params/bounds/status type that the reader found
    damaged (:attr:`BagReader.damage`: fewer messages read than listed, a type that differs in the
    storage, stored but unlisted) is refused: replaying its readable part would be part of a session.
    """
    notes: list[str] = []
    out: dict[str, str | None] = {}
    listing = ", ".join(f"{t} ({i.msgtype})" for t, i in sorted(reader.topics.items())) or "none"
    for role, default in DEFAULT_TOPICS.items():
        flag = given.get(role)
        expected = TOPIC_TYPES[role]
        if flag:
            if flag not in reader.topics:
                why = f" ({reader.damage[flag]})" if flag in reader.damage else ""
                raise ReplayError(f"{reader.path}: no topic {flag} (--{role}-topic){why}; topics in the bag: {listing}")
            topic: str | None = flag
        elif default in reader.topics:
            topic = default
        else:
            same = [t for t, i in reader.topics.items() if i.msgtype == expected]
            topic = same[0] if len(same) == 1 else None
            if topic:
                notes.append(f"no {default}: using {topic}, the only {expected} topic")
        if topic is not None and reader.topics[topic].msgtype != expected:
            raise ReplayError(
                f"{reader.path}: unknown message type {reader.topics[topic].msgtype!r} on {topic}: expected {expected}"
            )
        out[role] = topic
    _refuse_damage(reader, out, notes)
    if out["params"] is None and out["bounds"] is None and out["config"] is None:
        raise ReplayError(
            f"{reader.path}: nothing to replay: no topic {DEFAULT_TOPICS['params']}, {DEFAULT_TOPICS['bounds']} or "
            f"{DEFAULT_TOPICS['config']} (nor one of their types); topics in the bag: {listing}"
        )
    return out, notes


def _refuse_damage(reader: BagReader, chosen: Mapping[str, str | None], notes: list[str]) -> None:
    """ReplayError for damage on a topic the replay uses or could have used; a note for the others."""
    role_of = {t: role for role, t in chosen.items() if t}
    for role, default in DEFAULT_TOPICS.items():
        role_of.setdefault(default, role)
    for t in {*reader.topics, *reader.stored_types}:
        types = {reader.topics[t].msgtype} if t in reader.topics else set()
        for role in ("params", "bounds", "status"):
            if TOPIC_TYPES[role] in types | reader.stored_types.get(t, set()):
                role_of.setdefault(t, role)
    for topic, text in sorted(reader.damage.items()):
        used_as = role_of.get(topic)
        if used_as is None:
            notes.append(f"{text} (not a topic the replay uses)")
            continue
        raise ReplayError(f"{reader.path}: {text}; expected {TOPIC_TYPES[used_as]} on {topic}, all of its messages")


def _require_cited_inputs(reader: BagReader, chosen: Mapping[str, str | None], statuses: Sequence[tuple[int, Any]]) -> None:
    """The statuses answer ControllerParams / DisturbanceBounds messages, but the bag has no topic for them: refuse.

    Without the topic every recorded verdict but the start-up one would have no replayed run; that is
    a missing topic (exit 2), not a list of differences.
    """
    listing = ", ".join(f"{t} ({i.msgtype})" for t, i in sorted(reader.topics.items())) or "none"
    for role, field_ in (("params", "params_seq"), ("bounds", "bounds_seq")):
        cited = max((int(getattr(s, field_)) for _, s in statuses), default=0)
        if cited > 0 and chosen.get(role) is None:
            what = "ControllerParams" if role == "params" else "DisturbanceBounds"
            raise ReplayError(
                f"{reader.path}: no topic {DEFAULT_TOPICS[role]} (expected {TOPIC_TYPES[role]}, found none), but the recorded "
                f"statuses answer {what} #1 to #{cited}; topics in the bag: {listing} (give --{role}-topic if they are on another)"
            )

