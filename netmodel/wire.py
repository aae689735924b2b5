"""Wire format: msgpack maps with a schema version, encoded and decoded defensively.

Four message kinds travel over zenoh:

* pose (robot -> robots, through the network model): ``v, id, seq, t, p``; ``h``, the
  robot's heading in radians, in [-pi, pi], when it has one (``swarm.dynamics =
  "unicycle"``; absent for a point that moves as a single integrator); and ``m``, the law's
  message of that tick when it has one (:func:`encode_message`, below);
* truth (robot -> supervisor, not through it): the pose plus ``u`` (commanded control), ``mode``,
  ``pid``, ``neighbors`` (ids used in this control step), ``residual`` (distance to the point its
  law drives it to; nil before its first step), ``counters`` and ``r``, the law's report (names
  of :data:`REPORT_NAME` to finite floats; absent when it has none);
* command (supervisor -> robot): ``v, cmd, t`` plus free fields;
* deliveries (relay -> one robot, ``netmodel.relay``): the poses the relay's network model
  delivers to that robot for one of its ticks, ``v, n, tick, c`` (the model's six counts for
  it) and the columns ``id`` (int32), ``seq`` (int64), ``t``, ``p`` and ``avail`` (float64,
  ``p`` as x, y pairs), each the little-endian bytes of its array, so a robot decodes its
  neighbours in a few numpy calls; and the relay's own ``counters`` (refusals by reason) to
  the supervisor; with ``h`` (float64, NaN where a pose had no heading; absent when none had)
  and ``m``, the messages that came with those poses (a list aligned with the columns,
  ``nil`` where a pose carried none).

A law's message (``agent.laws``: a law's optional ``message(view)``) is msgpack: numbers,
strings, bools, bytes, lists, maps with string keys, and numpy arrays of bool, int or float
(an ext type of its own, :data:`ARRAY_EXT`: dtype, shape and little-endian bytes). It travels as
opaque bytes inside the pose message, so the relay forwards it without reading it; the robot
that takes the pose in decodes it (:func:`decode_message`) and refuses it, with its pose, as
``message`` if it does not decode into exactly those types. It arrives immutable: lists as
tuples, maps as read-only mappings (``types.MappingProxyType``), arrays read-only, so the
simulator can share one decoded message among the robots it reaches.

Every parser (``parse_pose``, ``parse_truth``, ``parse_command``) returns the message or the
:class:`Refusal` that says why it was refused, and never raises on any input: a malformed,
oversized, NaN-carrying or foreign message is something for the caller to count (by reason) and
drop, never a reason for a robot process to crash. ``decode_*`` are the same with ``None`` for
any refusal, for callers that do not count. What is checked, in this order, and why:

* size first (``MAX_BYTES`` for poses, and the run's ``network.max_message_bytes`` more for
  a law's message, before unpacking, so a huge payload costs nothing): ``oversize``;
* it must unpack to a msgpack map: else ``malformed``;
* the schema version ``v`` must equal :data:`SCHEMA`, so a mixed-version run fails loudly in the
  counters rather than mis-reading fields: ``version``;
* types are exact: ``bool`` is not an integer (msgpack keeps them apart, Python does not), ints
  are accepted where floats are expected; sequence numbers non-negative, times and coordinates
  finite, a heading in [-pi, pi]: else ``malformed``;
* ids must lie in ``[0, n_robots)`` (a message from another run or a stale robot):
  ``foreign_id``; and equal the id at the end of the zenoh key it came on, when the caller
  passes that (``key_id``): ``key_mismatch``;
* positions must lie in Q, the unit square, widened by :data:`Q_MARGIN`: ``outside_q``. Robots
  clip every step to Q exactly (``agent.dynamics.integrate``) and start in it, so the margin
  only forgives rounding by another implementation.

A batch of poses is checked as a whole first (size, map, version, columns of ``n`` entries each)
and refused whole as ``malformed`` if its shape is wrong; then entry by entry, in the same order
as a single pose (``malformed`` for a negative seq or a non-finite number, ``foreign_id``,
``outside_q``), dropping only the entries refused.

``clock_gap`` (a send time more than :data:`MAX_CLOCK_GAP_S` from the receiver's clock) is the
receiver's to judge: the robot and the relay refuse such poses (``agent.logic``,
``netmodel.relay``) and the supervisor such telemetry.

Extra keys are ignored, so a later schema can add fields without breaking older readers as long
as it keeps the meaning of the existing ones (otherwise it must bump ``v``).
"""

from __future__ import annotations

import enum
import math
import numbers
import re
import struct
from collections.abc import Iterable, Mapping, Sequence
import types
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import msgpack
import numpy as np

SCHEMA = 2  # 2: poses carry the heading of a unicycle
MAX_CLOCK_GAP_S = 60.0  # a pose sent further than this from the receiver's clock is refused
MAX_BYTES = 1024  # a pose is about 40 bytes
TRUTH_MAX_BYTES = 64 * 1024  # neighbour lists and counters grow with the swarm
COMMAND_MAX_BYTES = 4096
MAX_BATCH = 4096  # poses in one relayed message
# Up to this many entries, Python scalars beat numpy's calls: a relayed robot's message holds its
# few neighbours' poses, and parsing and taking ten took half as long so (benchmarks/tick_parts.py,
# "receive", at this change and before it: docs/benchmarks.md)
FEW = 16
# Up to this many poses, a relay's message to a robot is parsed and taken in Python scalars
# (parse_few_deliveries): against parse_deliveries' numpy columns, parsing and taking 10 took
# 25 against 58 us, 25 (a robot's neighbours at 200 robots, range 0.2) 43 against 103 and 60
# 90 against 116 (the same sitting; benchmarks/tick_parts.py --neighbours N, "receive" against
# "receive, the numpy way", hot)
FEW_DELIVERED = 64
DELIVERIES_MAX_BYTES = 64 + MAX_BATCH * 52 + 64  # header, 4 + 8 + 8 + 16 + 8 + 8 bytes an entry, slack
MODES = ("run", "frozen", "silent", "stopped", "idle")
COMMANDS = ("start", "stop", "crash", "freeze", "silent", "resume")
ARRAY_EXT = 1  # the msgpack ext type of a numpy array in a law's message
ARRAY_KINDS = "biuf"  # bool, signed and unsigned int, float: the arrays a message may carry
REPORT_NAME = re.compile(r"[A-Za-z0-9_]+")  # a figure a law reports (agent.laws)

Q_MARGIN = 1e-6  # how far outside the unit square a position may be and still be believed

_UNPACK_ERRORS = (ValueError, TypeError, OverflowError, msgpack.UnpackException)


class Refusal(enum.StrEnum):
    """Why a message was refused; receivers count ``refused_<kind>_<reason>``."""

    MALFORMED = "malformed"  # not msgpack, not a map, a field missing or of the wrong type
    OVERSIZE = "oversize"  # more bytes than its kind may have
    VERSION = "version"  # another schema version
    FOREIGN_ID = "foreign_id"  # a robot id outside [0, n_robots)
    KEY_MISMATCH = "key_mismatch"  # the id in the message is not the id of its key
    CLOCK_GAP = "clock_gap"  # sent further from the receiver's clock than it believes
    OUTSIDE_Q = "outside_q"  # a position outside the unit square (beyond Q_MARGIN)
    MESSAGE = "message"  # a law's message that does not decode into what a message may hold


REFUSALS = tuple(Refusal)
KINDS = ("pose", "cmd", "truth")  # the message kinds receivers count refusals of


def refusal_key(kind: str, reason: Refusal | str) -> str:
    """The counter of refused ``kind`` messages for ``reason``: ``refused_pose_outside_q``."""
    return f"refused_{kind}_{Refusal(reason).value}"


@dataclass(frozen=True, slots=True)
class Pose:
    id: int
    seq: int
    t: float
    p: tuple[float, float]
    message: bytes | None = field(default=None, kw_only=True)  # the law's, encoded
    heading: float | None = field(default=None, kw_only=True)  # radians; None: a point


@dataclass(frozen=True, slots=True)
class Truth(Pose):
    """A pose plus what only the supervisor is told."""

    u: tuple[float, float]
    mode: str
    pid: int
    neighbors: tuple[int, ...]
    counters: dict[str, int | float]
    residual: float = math.nan
    report: dict[str, float] = field(default_factory=dict)  # the law's figures, by name
    # False: ``counters`` holds only those that changed since the robot's previous counters
    # (agent.robot sends most of them so, link.Merged.update takes them)
    counters_full: bool = True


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


def _heading(m: dict) -> float | None | Refusal:
    """The heading of a pose's map (None where it has none), or MALFORMED."""
    if "h" not in m:
        return None
    h = _finite(m["h"])
    return h if h is not None and -math.pi <= h <= math.pi else Refusal.MALFORMED


def _in_q(p: tuple[float, float]) -> bool:
    return all(-Q_MARGIN <= c <= 1.0 + Q_MARGIN for c in p)


def _unpack(payload: Any, limit: int) -> dict | Refusal:
    """The top-level map of a payload of at most ``limit`` bytes with our schema, or why not."""
    if isinstance(payload, memoryview):
        payload = payload.tobytes()
    if not isinstance(payload, (bytes, bytearray)):
        return Refusal.MALFORMED
    if len(payload) > limit:
        return Refusal.OVERSIZE
    try:
        m = msgpack.unpackb(payload, raw=False)
    except _UNPACK_ERRORS:
        return Refusal.MALFORMED
    if not isinstance(m, dict) or "v" not in m:
        return Refusal.MALFORMED
    if not _is_int(m["v"]) or m["v"] != SCHEMA:
        return Refusal.VERSION
    return m


def _header(m: dict, n_robots: int, key_id: int | None | bool) -> Pose | Refusal:
    """The (id, seq, t, p, heading) fields shared by pose and truth, validated, or why not."""
    rid, seq, t, p = m.get("id"), m.get("seq"), m.get("t"), m.get("p")
    # the usual message, as our encoders make it: ints, floats and a list of two floats (a relay
    # and a supervisor check thousands a second); anything else by the general checks
    if type(t) is float and type(p) is list and len(p) == 2 and type(p[0]) is float \
            and type(p[1]) is float and math.isfinite(t) and math.isfinite(p[0]) and math.isfinite(p[1]):
        p = (p[0], p[1])
    else:
        t, p = _finite(t), _pair(p)
    h = _heading(m) if "h" in m else None
    if not (type(rid) is int and type(seq) is int and seq >= 0) or t is None or p is None \
            or h is Refusal.MALFORMED:
        return Refusal.MALFORMED
    if not 0 <= rid < n_robots:
        return Refusal.FOREIGN_ID
    if key_id is not False and rid != key_id:
        return Refusal.KEY_MISMATCH
    if not _in_q(p):
        return Refusal.OUTSIDE_Q
    return Pose(rid, seq, t, p, heading=h)


def _pose_map(robot_id: int, seq: int, sent_at: float, pos: Sequence[float],
              heading: float | None = None) -> dict[str, Any]:
    m = {"v": SCHEMA, "id": int(robot_id), "seq": int(seq), "t": float(sent_at),
         "p": [float(pos[0]), float(pos[1])]}
    if heading is not None and heading == heading:  # NaN: a point, as None
        m["h"] = float(heading)
    return m


def encode_pose(robot_id: int, seq: int, sent_at: float, pos: Sequence[float],
                message: bytes | None = None, heading: float | None = None) -> bytes:
    """A pose message (``pos`` may be a numpy array; values are converted to Python types),
    with the law's ``message`` (:func:`encode_message`) if it has one and the robot's
    ``heading`` if it is a unicycle."""
    m = _pose_map(robot_id, seq, sent_at, pos, heading)
    if message is not None:
        m["m"] = message
    return msgpack.packb(m)


def parse_pose(payload: Any, n_robots: int, key_id: int | None | bool = False,
               message_bytes: int = 0) -> Pose | Refusal:
    """The pose in ``payload``, or why it is refused. ``key_id``: the id at the end of the key
    it came on (None if that is not an id); False (the default) skips that check.
    ``message_bytes``: the most a law's message may have (``network.max_message_bytes``); the
    message stays encoded (:func:`decode_message` is the receiver's)."""
    m = _unpack(payload, MAX_BYTES + message_bytes)
    if isinstance(m, Refusal):
        return m
    message = m.get("m")
    if message is not None and not isinstance(message, bytes):
        return Refusal.MALFORMED
    if message is not None and len(message) > message_bytes:
        return Refusal.OVERSIZE
    h = _header(m, n_robots, key_id)
    return h if isinstance(h, Refusal) or message is None else \
        Pose(h.id, h.seq, h.t, h.p, message=message, heading=h.heading)


def decode_pose(payload: Any, n_robots: int) -> Pose | None:
    """The pose in ``payload``, or None if it is refused."""
    m = parse_pose(payload, n_robots)
    return None if isinstance(m, Refusal) else m


# ---- a law's message -----------------------------------------------------------------------


class MessageError(ValueError):
    """A law's message that cannot travel: msgpack cannot carry it, or it is too large."""


def _to_msgpack(obj: Any) -> Any:
    """What msgpack cannot pack by itself: numpy arrays (as :data:`ARRAY_EXT`) and scalars."""
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind not in ARRAY_KINDS:
            raise MessageError(f"an array of dtype {obj.dtype} (bool, int and float arrays travel)")
        a = np.ascontiguousarray(obj, dtype=obj.dtype.newbyteorder("<"))
        return msgpack.ExtType(ARRAY_EXT, msgpack.packb([a.dtype.str, list(a.shape), a.tobytes()]))
    if isinstance(obj, np.generic) and obj.dtype.kind in ARRAY_KINDS:
        return obj.item()
    if isinstance(obj, int):
        raise MessageError(f"an integer beyond 64 bits ({obj})")
    raise MessageError(f"msgpack cannot carry a {type(obj).__name__}")


def encode_message(message: Any, limit: int) -> bytes:
    """A law's message as the bytes that ride with its pose; :class:`MessageError` if it
    holds what a message may not (a map key that is not a string, a set, an object array),
    or takes more than ``limit`` bytes."""
    try:
        raw = msgpack.packb(message, default=_to_msgpack)
    except MessageError:
        raise
    except (TypeError, ValueError, OverflowError) as exc:  # an int too large, a recursion
        raise MessageError(f"msgpack cannot carry it ({exc})") from None
    if len(raw) > limit:
        raise MessageError(f"{len(raw)} bytes, more than network.max_message_bytes = {limit}")
    if isinstance(decode_message(raw), Refusal):  # a non-string map key: receivers would refuse it
        raise MessageError("a map key that is not a string")
    return raw


def _array(code: int, data: bytes) -> np.ndarray:
    if code != ARRAY_EXT:
        raise ValueError(f"ext type {code}")
    dtype, shape, buf = msgpack.unpackb(data, raw=False)
    dtype = np.dtype(dtype)
    if dtype.kind not in ARRAY_KINDS or dtype.byteorder == ">" or not isinstance(shape, list) \
            or not all(_is_int(d) and d >= 0 for d in shape) or not isinstance(buf, bytes) \
            or len(buf) != math.prod(shape) * dtype.itemsize:
        raise ValueError("not an array")
    return np.frombuffer(buf, dtype).reshape(shape)  # read-only: it is the message's bytes


def _mapping(pairs: list) -> types.MappingProxyType:
    if not all(isinstance(k, str) for k, _ in pairs):
        raise ValueError("a map key that is not a string")
    return types.MappingProxyType(dict(pairs))


def decode_message(raw: bytes) -> Any:
    """A law's message from its bytes (sequences as tuples, maps read-only, arrays read-only
    numpy arrays), or :attr:`Refusal.MESSAGE` if they hold anything else."""
    try:
        return msgpack.unpackb(raw, raw=False, use_list=False, ext_hook=_array,
                               object_pairs_hook=_mapping, strict_map_key=False)
    except (*_UNPACK_ERRORS, KeyError, AttributeError):
        return Refusal.MESSAGE


def _number(v: Any) -> int | float:
    """A counter that msgpack cannot pack by itself (a numpy scalar) as a Python number."""
    if isinstance(v, numbers.Integral):
        return int(v)
    if isinstance(v, numbers.Real):
        return float(v)
    raise TypeError(f"a counter must be a number, not a {type(v).__name__}")


def encode_truth(robot_id: int, seq: int, sent_at: float, pos: Sequence[float],
                 u: Sequence[float], mode: str, pid: int, neighbors: Iterable[int],
                 counters: Mapping[str, int | float], residual: float = math.nan,
                 report: Mapping[str, float] | None = None, heading: float | None = None,
                 counters_full: bool = True) -> bytes:
    """A robot's telemetry for the supervisor (numpy scalars are converted); ``counters``: its
    counters by name (str); ``report``: its law's figures (finite floats by name);
    ``heading``: a unicycle's; ``counters_full``: False when ``counters`` are only those that
    changed since the previous ones sent."""
    m = _pose_map(robot_id, seq, sent_at, pos, heading)
    # the counters as they are, and msgpack asks _number only for what it cannot pack itself:
    # a robot's hold one counter per delay bin it ever filled, hundreds of them, which a
    # conversion of each in Python made most of a report's cost
    m.update(u=[float(u[0]), float(u[1])], mode=str(mode), pid=int(pid),
             neighbors=[int(j) for j in neighbors], counters=dict(counters),
             residual=float(residual) if math.isfinite(residual) else None)
    if report:
        m["r"] = {str(k): float(v) for k, v in report.items()}
    if not counters_full:
        m["cf"] = False
    return msgpack.packb(m, default=_number)


def parse_truth(payload: Any, n_robots: int, key_id: int | None | bool = False) -> Truth | Refusal:
    """The telemetry in ``payload`` (up to ``TRUTH_MAX_BYTES``), or why it is refused
    (``key_id`` as for :func:`parse_pose`)."""
    m = _unpack(payload, TRUTH_MAX_BYTES)
    if isinstance(m, Refusal):
        return m
    u, mode, pid = _pair(m.get("u")), m.get("mode"), m.get("pid")
    neighbors, counters, report = m.get("neighbors"), m.get("counters"), m.get("r", {})
    residual = math.nan if m.get("residual") is None else _finite(m["residual"])
    full = m.get("cf", True)
    malformed = (
        residual is None or residual < 0 or type(full) is not bool
        or not isinstance(report, dict) or not all(
            isinstance(k, str) and REPORT_NAME.fullmatch(k) and _finite(v) is not None for k, v in report.items())
        or u is None or not isinstance(mode, str) or mode not in MODES
        or not (_is_int(pid) and pid >= 0)
        or not isinstance(neighbors, list) or not all(type(j) is int for j in neighbors)
        or not isinstance(counters, dict) or not all(type(k) is str for k in counters) or not all(
            type(v) is int or (type(v) is float and math.isfinite(v)) for v in counters.values()))
    h = _header(m, n_robots, key_id)
    if malformed or isinstance(h, Refusal):  # a wrong type outranks what the fields say
        return Refusal.MALFORMED if malformed else h
    if not all(0 <= j < n_robots for j in neighbors):
        return Refusal.FOREIGN_ID
    return Truth(*(getattr(h, f) for f in ("id", "seq", "t", "p")), u, mode, pid,
                 tuple(neighbors), counters, residual, {k: float(v) for k, v in report.items()},
                 full, heading=h.heading)


def decode_truth(payload: Any, n_robots: int) -> Truth | None:
    """The telemetry in ``payload``, or None if it is refused."""
    m = parse_truth(payload, n_robots)
    return None if isinstance(m, Refusal) else m


def encode_command(cmd: str, t: float, **fields: Any) -> bytes:
    """A supervisor command; ``t`` is the supervisor's send time, ``fields`` are extra data."""
    if cmd not in COMMANDS:
        raise ValueError(f"unknown command {cmd!r} (known: {', '.join(COMMANDS)})")
    if "v" in fields:
        raise ValueError("'v' is reserved for the schema version")
    return msgpack.packb({**fields, "v": SCHEMA, "cmd": cmd, "t": float(t)})


def parse_command(payload: Any) -> dict[str, Any] | Refusal:
    """The command map (``v``, ``cmd``, ``t`` and any extra fields), or why it is refused."""
    m = _unpack(payload, COMMAND_MAX_BYTES)
    if isinstance(m, Refusal):
        return m
    cmd = m.get("cmd")
    if not isinstance(cmd, str) or cmd not in COMMANDS or _finite(m.get("t")) is None:
        return Refusal.MALFORMED
    return m


def decode_command(payload: Any) -> dict[str, Any] | None:
    """The command map, or None if it is refused."""
    m = parse_command(payload)
    return None if isinstance(m, Refusal) else m


# ---- a relay's deliveries to one robot (netmodel.relay) ------------------------------------

@dataclass(frozen=True, slots=True)
class PoseBatch:
    """Poses of several robots, as columns: ids, seqs, send times, positions (k x 2)."""

    ids: np.ndarray
    seqs: np.ndarray
    t: np.ndarray
    p: np.ndarray


_COLUMNS = (("id", "<i4", 4), ("seq", "<i8", 8), ("t", "<f8", 8), ("p", "<f8", 16))  # bytes an entry


def _batch_columns(payload: Any, limit: int) -> tuple[int, tuple[bytes, ...], dict] | Refusal:
    """The entry count, raw pose columns and map of a message of poses of at most ``limit``
    bytes, checked for shape only, or why it is refused."""
    m = _unpack(payload, limit)
    if isinstance(m, Refusal):
        return m
    n = m.get("n")
    if not (_is_int(n) and 0 <= n <= MAX_BATCH):
        return Refusal.MALFORMED
    cols = tuple([m.get(key) for key, _, _ in _COLUMNS])
    for raw, (_, _, size) in zip(cols, _COLUMNS):
        if not isinstance(raw, bytes) or len(raw) != n * size:
            return Refusal.MALFORMED
    return n, cols, m


def finite(a: np.ndarray) -> bool:
    """Whether every value of ``a`` is finite (the usual case: one reduction, or for a few
    values Python scalars: the positions of FEW poses too, as np.errstate alone costs more)."""
    if len(a) <= 2 * FEW:
        return all(map(math.isfinite, a.tolist()))
    with np.errstate(over="ignore"):  # finite values that overflow their sum: found by the caller
        return bool(np.isfinite(a.sum()))


def _all_pass(ids: np.ndarray, seqs: np.ndarray, t: np.ndarray, p: np.ndarray, n_robots: int) -> bool:
    """Whether every entry passes a pose's checks: the usual case, decided in a few reductions,
    or for a robot's few neighbours in Python scalars (numpy's per-call cost dominates there)."""
    if not len(ids):
        return True
    if not (finite(t) and finite(p.ravel())):
        return False
    if len(ids) <= FEW:
        xy, i = p.ravel().tolist(), ids.tolist()
        return (min(seqs.tolist()) >= 0 and min(i) >= 0 and max(i) < n_robots
                and min(xy) >= -Q_MARGIN and max(xy) <= 1.0 + Q_MARGIN)
    return bool(seqs.min() >= 0 and ids.min() >= 0 and ids.max() < n_robots
                and p.min() >= -Q_MARGIN and p.max() <= 1.0 + Q_MARGIN)


def _check_entries(cols: list[bytes], n_robots: int) -> tuple[PoseBatch, np.ndarray | None, dict[Refusal, int]]:
    """The entries of the pose columns that pass a pose's checks, the mask of those kept
    (None: all), and the count of those refused by reason."""
    ids, seqs, t, p = (np.frombuffer(raw, dtype) for raw, (_, dtype, _) in zip(cols, _COLUMNS))
    p = p.reshape(-1, 2)
    if _all_pass(ids, seqs, t, p, n_robots):
        return PoseBatch(ids, seqs, t, p), None, {}
    bad = {Refusal.MALFORMED: (seqs < 0) | ~np.isfinite(t) | ~np.isfinite(p).all(axis=1)}
    bad[Refusal.FOREIGN_ID] = ~bad[Refusal.MALFORMED] & ((ids < 0) | (ids >= n_robots))
    seen = bad[Refusal.MALFORMED] | bad[Refusal.FOREIGN_ID]
    with np.errstate(invalid="ignore"):
        bad[Refusal.OUTSIDE_Q] = ~seen & ((p < -Q_MARGIN) | (p > 1.0 + Q_MARGIN)).any(axis=1)
    keep = ~(seen | bad[Refusal.OUTSIDE_Q])
    refused = {r: int(v.sum()) for r, v in bad.items() if v.any()}
    return PoseBatch(ids[keep], seqs[keep], t[keep], p[keep]), keep, refused


@dataclass(frozen=True, slots=True)
class Deliveries:
    """A deciding relay's message to one robot (``netmodel.relay``): the poses its network
    model delivers to that robot for its tick at ``tick`` (wall clock), when each became
    available, the model's counts for that robot (``Receiver.link_counts``), and the laws'
    messages that came with the poses (an object array aligned with them, each encoded
    message or None; None when no pose carried one) and their headings (float, NaN where a
    pose had none; None when none had)."""

    tick: float
    poses: PoseBatch
    available: np.ndarray
    counts: tuple[int, int, int, int, int, int]
    messages: np.ndarray | None = None
    headings: np.ndarray | None = None


def encode_deliveries(tick: float, ids: np.ndarray, seqs: np.ndarray, t: np.ndarray, p: np.ndarray,
                      available: np.ndarray, counts: Sequence[int],
                      messages: Sequence[bytes | None] | None = None,
                      headings: np.ndarray | None = None) -> bytes:
    """One :class:`Deliveries` message (at most MAX_BATCH poses): the pose columns,
    ``available`` (float64), the poses' encoded ``messages`` (None where one has none; the
    argument None where none has) and ``headings`` (NaN where one has none; None where none
    has)."""
    if len(ids) > MAX_BATCH:
        raise ValueError(f"{len(ids)} poses in one message, at most {MAX_BATCH}")
    cols = {"id": np.asarray(ids, "<i4"), "seq": np.asarray(seqs, "<i8"), "t": np.asarray(t, "<f8"),
            "p": np.asarray(p, "<f8"), "avail": np.asarray(available, "<f8")}
    m = {"v": SCHEMA, "n": len(ids), "tick": float(tick), "c": [int(c) for c in counts],
         **{k: v.tobytes() for k, v in cols.items()}}
    if messages is not None:
        listed = messages.tolist() if isinstance(messages, np.ndarray) else list(messages)
        if any(x is not None for x in listed):
            m["m"] = listed
    if headings is not None and len(headings):
        h = np.asarray(headings, "<f8")
        if any(x == x for x in h.tolist()):  # some heading is not NaN
            m["h"] = h.tobytes()
    return msgpack.packb(m)


def deliveries_bytes(n_robots: int, message_bytes: int) -> int:
    """The most a :class:`Deliveries` message to one robot of a swarm of ``n_robots`` may take,
    each pose with a message of up to ``message_bytes``."""
    return DELIVERIES_MAX_BYTES + (n_robots * (message_bytes + 5) if message_bytes else 0)


def parse_deliveries(payload: Any, n_robots: int, message_bytes: int = 0
                     ) -> tuple[Deliveries, dict[Refusal, int]] | Refusal:
    """The entries of a :class:`Deliveries` message that pass a pose's checks (and an
    ``available`` within MAX_CLOCK_GAP_S of its sending; a message of at most
    ``message_bytes``) and the count of those refused, by reason; or the refusal of the whole
    message (its shape, a non-finite ``tick``, counts that are not six non-negative ints,
    messages that are not one per pose)."""
    got = _batch_columns(payload, deliveries_bytes(n_robots, message_bytes))
    if isinstance(got, Refusal):
        return got
    n, cols, m = got
    tick, counts, avail, msgs = _finite(m.get("tick")), m.get("c"), m.get("avail"), m.get("m")
    heads = m.get("h")
    if tick is None or not isinstance(counts, list) or len(counts) != 6 \
            or not all(_is_int(c) and c >= 0 for c in counts) \
            or not isinstance(avail, bytes) or len(avail) != 8 * n \
            or (heads is not None and not (isinstance(heads, bytes) and len(heads) == 8 * n)) \
            or (msgs is not None and not (isinstance(msgs, list) and len(msgs) == n and all(
                x is None or isinstance(x, bytes) for x in msgs))):
        return Refusal.MALFORMED
    batch, keep, refused = _check_entries(list(cols), n_robots)
    available = np.frombuffer(avail, "<f8")
    messages = None
    if msgs is not None:
        messages = np.empty(n, dtype=object)
        messages[:] = msgs
    headings = None if heads is None else np.frombuffer(heads, "<f8")
    if keep is not None:
        available = available[keep]
        messages = None if messages is None else messages[keep]
        headings = None if headings is None else headings[keep]
    # not finite, or available further from its sending than a clock gap: junk, whose delay
    # would not even round to nanoseconds (1e300 s)
    with np.errstate(invalid="ignore"):
        drop = ~(np.abs(available - batch.t) <= MAX_CLOCK_GAP_S)
    if headings is not None:  # NaN (none) or in [-pi, pi]
        with np.errstate(invalid="ignore"):
            drop |= ~(np.isnan(headings) | (np.abs(headings) <= math.pi))
    if drop.any():
        refused[Refusal.MALFORMED] = refused.get(Refusal.MALFORMED, 0) + int(drop.sum())
    if messages is not None:
        big = ~drop & np.array([x is not None and len(x) > message_bytes for x in messages], dtype=bool)
        if big.any():
            refused[Refusal.OVERSIZE] = refused.get(Refusal.OVERSIZE, 0) + int(big.sum())
            drop |= big
    if drop.any():
        ok = ~drop
        batch, available = PoseBatch(batch.ids[ok], batch.seqs[ok], batch.t[ok], batch.p[ok]), available[ok]
        messages = None if messages is None else messages[ok]
        headings = None if headings is None else headings[ok]
    return Deliveries(float(tick), batch, available, tuple(counts), messages, headings), refused


class FewDeliveries(NamedTuple):
    """A :class:`Deliveries` message of the usual kind in Python scalars (tuples, as
    :func:`parse_few_deliveries` gives it): a few poses (up to ``FEW_DELIVERED``; none, for
    a robot with no neighbour), each passing a pose's checks, none with a message or a heading."""

    tick: float
    counts: list[int]
    ids: tuple[int, ...]
    seqs: tuple[int, ...]
    t: tuple[float, ...]
    xy: tuple[float, ...]  # x0, y0, x1, y1, ...
    available: tuple[float, ...]


_FEW_COLUMNS: dict[int, tuple[struct.Struct, struct.Struct, struct.Struct, struct.Struct]] = {}


def parse_few_deliveries(payload: Any, n_robots: int) -> FewDeliveries | None:
    """A relayed robot's usual message (:class:`FewDeliveries`) at a third of
    :func:`parse_deliveries`' cost (``benchmarks/tick_parts.py``, receive), or None for any
    other: more poses, a message or heading with one, anything :func:`parse_deliveries`
    refuses (which says why). It takes exactly the messages of that kind that
    :func:`parse_deliveries` takes whole, with the same values (tested)."""
    m = _unpack(payload, DELIVERIES_MAX_BYTES)
    if type(m) is not dict or "m" in m or "h" in m:
        return None
    n, tick, counts = m.get("n"), _finite(m.get("tick")), m.get("c")
    if type(n) is not int or not 0 <= n <= FEW_DELIVERED or tick is None or type(counts) is not list \
            or len(counts) != 6 or not all(type(c) is int and c >= 0 for c in counts):
        return None
    if (columns := _FEW_COLUMNS.get(n)) is None:
        columns = _FEW_COLUMNS[n] = tuple(struct.Struct(f"<{k * n}{code}") for k, code in
                                          ((1, "i"), (1, "q"), (1, "d"), (2, "d")))
    ints, longs, floats, pairs = columns
    raw = m.get("id"), m.get("seq"), m.get("t"), m.get("p"), m.get("avail")
    if not all(type(r) is bytes for r in raw):
        return None
    try:
        ids, seqs, t, xy, available = (ints.unpack(raw[0]), longs.unpack(raw[1]), floats.unpack(raw[2]),
                                       pairs.unpack(raw[3]), floats.unpack(raw[4]))
    except struct.error:  # a column of the wrong length
        return None
    if n and not (all(map(math.isfinite, xy)) and min(seqs) >= 0 and min(ids) >= 0 and max(ids) < n_robots
                  and min(xy) >= -Q_MARGIN and max(xy) <= 1.0 + Q_MARGIN):
        return None
    for x, a in zip(t, available):  # (false for a sending or availability that is not finite)
        if not abs(a - x) <= MAX_CLOCK_GAP_S:  # as parse_deliveries drops such an entry
            return None
    return FewDeliveries(tick, counts, ids, seqs, t, xy, available)


def encode_relay_report(counters: Mapping[str, int]) -> bytes:
    """A relay's counters (refused_pose_<reason> -> count) for the supervisor."""
    return msgpack.packb({"v": SCHEMA, "counters": {str(k): int(v) for k, v in counters.items()}})


def parse_relay_report(payload: Any) -> dict[str, int] | Refusal:
    m = _unpack(payload, COMMAND_MAX_BYTES)
    if isinstance(m, Refusal):
        return m
    c = m.get("counters")
    if not isinstance(c, dict) or not all(isinstance(k, str) and _is_int(v) and v >= 0 for k, v in c.items()):
        return Refusal.MALFORMED
    return c
