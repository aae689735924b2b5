"""Wire format: msgpack maps with a schema version, encoded and decoded defensively.

Three message kinds travel over zenoh:

* pose (robot -> robots, through the network model): ``v, id, seq, t, p``;
* truth (robot -> supervisor, not through it): the pose plus ``u`` (commanded control), ``mode``,
  ``pid``, ``neighbors`` (ids used in this control step), ``residual`` (distance to the point its
  law drives it to; nil before its first step) and ``counters``;
* command (supervisor -> robot): ``v, cmd, t`` plus free fields.

Every decoder returns ``None`` for anything it cannot trust, and never raises on any input:
a malformed, oversized, NaN-carrying or foreign message is something for the caller to count and
drop, never a reason for a robot process to crash. What is checked, and why:

* size first (``MAX_BYTES`` for poses, before unpacking, so a huge payload costs nothing);
* the schema version ``v`` must equal :data:`SCHEMA`, so a mixed-version run fails loudly in the
  counters rather than mis-reading fields;
* types are exact: ``bool`` is not an integer (msgpack keeps them apart, Python does not), ints
  are accepted where floats are expected;
* ids must lie in ``[0, n_robots)`` (a message from another run or a stale robot is foreign),
  sequence numbers must be non-negative, times and coordinates finite.

Extra keys are ignored, so a later schema can add fields without breaking older readers as long
as it keeps the meaning of the existing ones (otherwise it must bump ``v``).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import msgpack

SCHEMA = 1
MAX_BYTES = 1024  # a pose is about 40 bytes
TRUTH_MAX_BYTES = 64 * 1024  # neighbour lists and counters grow with the swarm
COMMAND_MAX_BYTES = 4096
MODES = ("run", "frozen", "silent", "stopped", "idle")
COMMANDS = ("start", "stop", "crash", "freeze", "silent", "resume")

_UNPACK_ERRORS = (ValueError, TypeError, OverflowError, msgpack.UnpackException)


@dataclass(frozen=True, slots=True)
class Pose:
    id: int
    seq: int
    t: float
    p: tuple[float, float]


@dataclass(frozen=True, slots=True)
class Truth(Pose):
    """A pose plus what only the supervisor is told."""

    u: tuple[float, float]
    mode: str
    pid: int
    neighbors: tuple[int, ...]
    counters: dict[str, int | float]
    residual: float = math.nan


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _finite(v: Any) -> float | None:
    """``v`` as a float if it is a finite int or float (not a bool), else None."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    f = float(v)
    return f if math.isfinite(f) else None


def _pair(v: Any) -> tuple[float, float] | None:
    """``v`` as a finite (x, y) if it is a list of two finite numbers, else None."""
    if not isinstance(v, list) or len(v) != 2:
        return None
    x, y = _finite(v[0]), _finite(v[1])
    return None if x is None or y is None else (x, y)


def _unpack(payload: Any, limit: int) -> dict | None:
    """The top-level map of a payload of at most ``limit`` bytes with our schema, else None."""
    if isinstance(payload, memoryview):
        payload = payload.tobytes()
    if not isinstance(payload, (bytes, bytearray)) or len(payload) > limit:
        return None
    try:
        m = msgpack.unpackb(payload, raw=False)
    except _UNPACK_ERRORS:
        return None
    if not isinstance(m, dict) or not _is_int(m.get("v")) or m["v"] != SCHEMA:
        return None
    return m


def _header(m: dict, n_robots: int) -> tuple[int, int, float, tuple[float, float]] | None:
    """The (id, seq, t, p) fields shared by pose and truth, validated, else None."""
    rid, seq, t, p = m.get("id"), m.get("seq"), _finite(m.get("t")), _pair(m.get("p"))
    if not (_is_int(rid) and 0 <= rid < n_robots and _is_int(seq) and seq >= 0):
        return None
    if t is None or p is None:
        return None
    return rid, seq, t, p


def _pose_map(robot_id: int, seq: int, sent_at: float, pos: Sequence[float]) -> dict[str, Any]:
    return {"v": SCHEMA, "id": int(robot_id), "seq": int(seq), "t": float(sent_at),
            "p": [float(pos[0]), float(pos[1])]}


def encode_pose(robot_id: int, seq: int, sent_at: float, pos: Sequence[float]) -> bytes:
    """A pose message (``pos`` may be a numpy array; values are converted to Python types)."""
    return msgpack.packb(_pose_map(robot_id, seq, sent_at, pos))


def decode_pose(payload: Any, n_robots: int) -> Pose | None:
    """The pose in ``payload``, or None if it is malformed, oversized or foreign."""
    m = _unpack(payload, MAX_BYTES)
    h = None if m is None else _header(m, n_robots)
    return None if h is None else Pose(*h)


def _number(v: Any) -> int | float:
    return int(v) if isinstance(v, numbers.Integral) else float(v)


def encode_truth(robot_id: int, seq: int, sent_at: float, pos: Sequence[float],
                 u: Sequence[float], mode: str, pid: int, neighbors: Iterable[int],
                 counters: Mapping[str, int | float], residual: float = math.nan) -> bytes:
    """A robot's telemetry for the supervisor (numpy scalars are converted)."""
    m = _pose_map(robot_id, seq, sent_at, pos)
    m.update(u=[float(u[0]), float(u[1])], mode=str(mode), pid=int(pid),
             neighbors=[int(j) for j in neighbors],
             counters={str(k): _number(v) for k, v in counters.items()},
             residual=float(residual) if math.isfinite(residual) else None)
    return msgpack.packb(m)


def decode_truth(payload: Any, n_robots: int) -> Truth | None:
    """The telemetry in ``payload`` (up to ``TRUTH_MAX_BYTES``), or None if it is not valid."""
    m = _unpack(payload, TRUTH_MAX_BYTES)
    h = None if m is None else _header(m, n_robots)
    if h is None:
        return None
    u, mode, pid = _pair(m.get("u")), m.get("mode"), m.get("pid")
    neighbors, counters = m.get("neighbors"), m.get("counters")
    residual = math.nan if m.get("residual") is None else _finite(m["residual"])
    if residual is None or residual < 0:
        return None
    if u is None or not isinstance(mode, str) or mode not in MODES or not (_is_int(pid) and pid >= 0):
        return None
    if not isinstance(neighbors, list) or not all(_is_int(j) and 0 <= j < n_robots for j in neighbors):
        return None
    if not isinstance(counters, dict) or not all(
            isinstance(k, str) and (_is_int(v) or _finite(v) is not None) for k, v in counters.items()):
        return None
    return Truth(*h, u, mode, pid, tuple(neighbors), dict(counters), residual)


def encode_command(cmd: str, t: float, **fields: Any) -> bytes:
    """A supervisor command; ``t`` is the supervisor's send time, ``fields`` are extra data."""
    if cmd not in COMMANDS:
        raise ValueError(f"unknown command {cmd!r} (known: {', '.join(COMMANDS)})")
    if "v" in fields:
        raise ValueError("'v' is reserved for the schema version")
    return msgpack.packb({**fields, "v": SCHEMA, "cmd": cmd, "t": float(t)})


def decode_command(payload: Any) -> dict[str, Any] | None:
    """The command map (``v``, ``cmd``, ``t`` and any extra fields), or None if it is not valid."""
    m = _unpack(payload, COMMAND_MAX_BYTES)
    if m is None or m.get("cmd") not in COMMANDS or _finite(m.get("t")) is None:
        return None
    return m
