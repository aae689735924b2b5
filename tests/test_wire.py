"""Wire format: round trips, and parsers that say why they refuse, never raise, on hostile input."""

from __future__ import annotations

import math
import random

import msgpack
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from swarm_emulator.agent.dynamics import integrate
from swarm_emulator.netmodel.wire import (
    COMMANDS,
    MAX_BYTES,
    MAX_CLOCK_GAP_S,
    MODES,
    Q_MARGIN,
    SCHEMA,
    Pose,
    Refusal,
    Truth,
    decode_command,
    decode_message,
    decode_pose,
    decode_truth,
    encode_command,
    encode_message,
    encode_pose,
    encode_truth,
    parse_command,
    parse_few_deliveries,
    parse_pose,
    parse_truth,
)

N = 10
MESSAGE_BYTES = 256  # network.max_message_bytes of the fuzzed receivers


def pose_map(**kw) -> bytes:
    m = {"v": SCHEMA, "id": 3, "seq": 7, "t": 1.5, "p": [0.25, 0.75]}
    m.update(kw)
    return msgpack.packb(m)


def test_pose_round_trip():
    payload = encode_pose(3, 7, 1.5, np.array([0.25, 0.75]))
    assert len(payload) < 64
    assert decode_pose(payload, N) == Pose(3, 7, 1.5, (0.25, 0.75))
    assert decode_pose(bytearray(payload), N) == decode_pose(memoryview(payload), N)
    assert decode_pose(pose_map(t=2, p=[0, 1]), N) == Pose(3, 7, 2.0, (0.0, 1.0))  # ints are fine
    assert decode_pose(pose_map(extra="ignored"), N) == Pose(3, 7, 1.5, (0.25, 0.75))


M, O, V, F = Refusal.MALFORMED, Refusal.OVERSIZE, Refusal.VERSION, Refusal.FOREIGN_ID


@pytest.mark.parametrize("payload, reason", [
    (pose_map(p=[math.nan, 0.5]), M),
    (pose_map(p=[0.5, math.inf]), M),
    (pose_map(t=math.nan), M),
    (pose_map(t=-math.inf), M),
    (pose_map(id=N), F),
    (pose_map(id=-1), F),
    (pose_map(id=True), M),
    (pose_map(id=3.0), M),
    (pose_map(seq=-1), M),
    (pose_map(seq=False), M),
    (pose_map(v=1), V),  # schema 1: poses before headings
    (pose_map(h=math.nan), M),
    (pose_map(h=4.0), M),  # beyond pi
    (pose_map(h=True), M),
    (pose_map(h="east"), M),
    (pose_map(v=True), V),
    (pose_map(v="1"), V),
    (pose_map(p=[0.5]), M),
    (pose_map(p=[0.5, 0.5, 0.5]), M),
    (pose_map(p=[0.5, True]), M),
    (pose_map(p="ab"), M),
    (pose_map(t="1.5"), M),
    (pose_map(p=[1.5, 0.5]), Refusal.OUTSIDE_Q),
    (pose_map(p=[0.5, -0.01]), Refusal.OUTSIDE_Q),
    (msgpack.packb({"id": 3, "seq": 7, "t": 1.5, "p": [0.25, 0.75]}), M),  # no version
    (msgpack.packb([1, 3, 7, 1.5, [0.25, 0.75]]), M),  # not a map
    (msgpack.packb({b"v": 1, b"id": 3, b"seq": 7, b"t": 1.5, b"p": [0.25, 0.75]}), M),  # bytes keys
    (pose_map(pad="x" * MAX_BYTES), O),
    (pose_map()[:-1], M),  # truncated
    (pose_map() + b"\x00", M),  # trailing data
    (b"", M),
    (b"\xc1", M),  # a reserved byte, never valid msgpack
    ("a str, not bytes", M),
    (None, M),
])
def test_refused_pose_says_why(payload, reason):
    assert parse_pose(payload, N) is reason
    assert decode_pose(payload, N) is None


def test_an_id_its_key_does_not_carry_is_a_key_mismatch():
    payload = pose_map(id=3)
    assert parse_pose(payload, N, key_id=3) == Pose(3, 7, 1.5, (0.25, 0.75))
    assert parse_pose(payload, N, key_id=4) is Refusal.KEY_MISMATCH
    assert parse_pose(payload, N, key_id=None) is Refusal.KEY_MISMATCH  # a key without an id
    assert parse_pose(pose_map(id=N), N, key_id=N) is Refusal.FOREIGN_ID  # foreign comes first


def test_q_margin_boundary():
    for c in (-Q_MARGIN, 0.0, 1.0, 1.0 + Q_MARGIN):
        assert isinstance(parse_pose(pose_map(p=[c, 0.5]), N), Pose)
        assert isinstance(parse_pose(pose_map(p=[0.5, c]), N), Pose)
    for c in (-2 * Q_MARGIN, 1.0 + 2 * Q_MARGIN):
        assert parse_pose(pose_map(p=[c, 0.5]), N) is Refusal.OUTSIDE_Q
        assert parse_pose(pose_map(p=[0.5, c]), N) is Refusal.OUTSIDE_Q


finite = st.floats(-1e6, 1e6, allow_nan=False)
in_q = st.floats(0.0, 1.0)


@settings(max_examples=200, deadline=None)
@given(st.tuples(in_q, in_q), st.tuples(finite, finite), st.floats(0.0, 10.0), st.floats(0.0, 100.0))
def test_every_position_a_robot_can_reach_is_accepted(p, u, dt, max_speed):
    """What ``integrate`` produces from a point of Q is inside Q, so no honest robot is refused."""
    q = integrate(np.array(p), np.array(u), dt, max_speed)
    assert parse_pose(encode_pose(1, 1, 0.0, q), N) == Pose(1, 1, 0.0, (float(q[0]), float(q[1])))


def test_oversized_boundary():
    pad = "x" * 900
    ok = pose_map(pad=pad)
    body = len(ok) - len(pad)
    exact = pose_map(pad="x" * (MAX_BYTES - body))
    assert len(exact) == MAX_BYTES and decode_pose(exact, N) is not None
    assert parse_pose(pose_map(pad="x" * (MAX_BYTES - body + 1)), N) is Refusal.OVERSIZE


KEYS = ["v", "id", "seq", "t", "p", "u", "mode", "pid", "neighbors", "counters", "residual", "cmd"]
scalars = (st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.integers(-3, N + 3)
           | st.floats(allow_nan=True, allow_infinity=True) | st.floats(width=32)
           | st.text(max_size=8) | st.binary(max_size=8) | st.sampled_from(MODES + COMMANDS))
values = st.recursive(  # nested lists and maps of anything msgpack carries
    scalars,
    lambda children: st.lists(children, max_size=4)
    | st.dictionaries(st.text(max_size=4) | st.sampled_from(KEYS), children, max_size=6),
    max_leaves=20,
)
VALID_POSE = {"v": SCHEMA, "id": 3, "seq": 7, "t": 1.5, "p": [0.25, 0.75]}
VALID_TRUTH = {**VALID_POSE, "u": [0.1, -0.1], "mode": "run", "pid": 42, "neighbors": [0, 1],
               "counters": {"sent": 3}, "residual": 0.01}
VALID_COMMAND = {"v": SCHEMA, "cmd": "stop", "t": 2.0}


def shaped(valid: dict):
    """Maps with our fields, each either its valid value, a near miss or anything at all
    (wrong versions, bools where ints go, NaN, huge ints, bytes, nesting), some left out."""
    near = {"v": st.sampled_from([SCHEMA, 0, 2, True, 1.0, "1", None]),
            "id": st.integers(-2, N + 1), "p": st.lists(st.floats(-0.1, 1.1) | scalars, max_size=3),
            "neighbors": st.lists(st.integers(-1, N), max_size=4)}
    return st.fixed_dictionaries(
        {}, optional={k: st.just(v) | near.get(k, st.nothing()) | values for k, v in valid.items()})


messages = values | shaped(VALID_POSE) | shaped(VALID_TRUTH) | shaped(VALID_COMMAND)


def in_q(p) -> bool:
    return all(-Q_MARGIN <= c <= 1 + Q_MARGIN for c in p)


def check_all(payload, key_id=False) -> dict:
    """Every parser on ``payload``: a refusal, or a message whose every field can be trusted."""
    pose, truth, cmd = parse_pose(payload, N, key_id, MESSAGE_BYTES), parse_truth(payload, N, key_id), \
        parse_command(payload)
    if isinstance(pose, Pose) and pose.message is not None:  # what the robot that takes it in does
        assert len(pose.message) <= MESSAGE_BYTES
        if (decoded := decode_message(pose.message)) is Refusal.MESSAGE:
            pose = decoded
    for m in (pose, truth):
        assert isinstance(m, (Refusal, Pose))
        if isinstance(m, Pose):
            assert type(m.id) is int and 0 <= m.id < N and (key_id is False or m.id == key_id)
            assert type(m.seq) is int and m.seq >= 0
            assert math.isfinite(m.t) and in_q(m.p)
    assert isinstance(truth, Refusal) or (
        isinstance(truth, Truth) and truth.mode in MODES and all(math.isfinite(c) for c in truth.u)
        and all(type(j) is int and 0 <= j < N for j in truth.neighbors)
        and all(math.isfinite(v) for v in truth.counters.values()))
    assert isinstance(cmd, Refusal) or (
        isinstance(cmd, dict) and cmd["v"] == SCHEMA and cmd["cmd"] in COMMANDS
        and math.isfinite(cmd["t"]))
    return {"pose": pose, "truth": truth, "cmd": cmd}


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2048))
def test_never_raises_on_bytes(payload):
    check_all(payload)


@settings(max_examples=250, deadline=None)
@given(messages, st.sampled_from([False, None, 3, N]))
def test_never_raises_on_msgpack_values(obj, key_id):
    check_all(msgpack.packb(obj), key_id)


@settings(max_examples=150, deadline=None)
@given(messages)
def test_never_raises_on_single_precision_floats(obj):
    try:
        payload = msgpack.packb(obj, use_single_float=True)
    except OverflowError:  # a double beyond float32's range: no peer could send it like this
        assume(False)
    check_all(payload)


def test_never_raises_on_msgpack_oddities():
    nested = b"\x91" * 5000 + b"\xc0"  # arrays nested deeper than the unpacker's stack
    ext = msgpack.packb(msgpack.ExtType(5, b"abc"))
    bad_timestamp = b"\xd7\xff" + b"\xff" * 8  # timestamp ext with nanoseconds out of range
    huge_len = b"\xdd\xff\xff\xff\xff"  # array header claiming 4 G elements
    for payload in (nested, ext, bad_timestamp, huge_len, msgpack.packb({"v": SCHEMA, 1: 2}),
                    msgpack.packb({"v": SCHEMA, "id": msgpack.ExtType(1, b"")})):
        results = check_all(payload)
        assert all(isinstance(r, Refusal) for r in results.values())


@settings(max_examples=200, deadline=None)
@given(st.integers(0, N - 1), st.integers(0, 2**63 - 1), st.floats(-1e12, 1e12),
       st.tuples(st.floats(0.0, 1.0), st.floats(0.0, 1.0)), st.none() | st.floats(-math.pi, math.pi))
def test_valid_poses_round_trip(rid, seq, t, p, heading):
    got = parse_pose(encode_pose(rid, seq, t, p, heading=heading), N, key_id=rid)
    assert got == Pose(rid, seq, t, p, heading=heading)
    assert parse_truth(encode_truth(rid, seq, t, p, (0, 0), "run", 1, [], {}, heading=heading), N).heading == heading


@settings(max_examples=200, deadline=None)
@given(st.integers(0, N - 1), st.sampled_from(MODES), st.integers(0, 2**31),
       st.lists(st.integers(0, N - 1), max_size=N),
       st.dictionaries(st.text(max_size=10), st.integers(-(2**63), 2**63 - 1) | st.floats(-1e9, 1e9),
                       max_size=30),
       st.none() | st.floats(0.0, 10.0), st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)))
def test_valid_truths_round_trip(rid, mode, pid, neighbors, counters, residual, u):
    payload = encode_truth(rid, 5, 2.5, (0.5, 0.25), u, mode, pid, neighbors, counters,
                           math.nan if residual is None else residual)
    t = parse_truth(payload, N, key_id=rid)
    assert isinstance(t, Truth) and t.counters == counters and t.neighbors == tuple(neighbors)
    assert (t.id, t.mode, t.pid, t.u) == (rid, mode, pid, u)
    assert math.isnan(t.residual) if residual is None else t.residual == residual


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(COMMANDS), st.floats(-1e12, 1e12),
       st.dictionaries(st.text(max_size=6).filter(lambda k: k not in ("v", "cmd", "t")),
                       st.integers(-(2**63), 2**63 - 1) | st.text(max_size=6) | st.floats(-1e9, 1e9),
                       max_size=5))
def test_valid_commands_round_trip(cmd, t, extra):
    assert parse_command(encode_command(cmd, t, **extra)) == {**extra, "v": SCHEMA, "cmd": cmd, "t": t}


def mutants(rng: random.Random, count: int):
    """``count`` payloads made from valid ones as a hostile or broken peer would: bytes flipped,
    cut or appended, a field replaced by a value of another type, ids and positions pushed out
    of range, another version, padding past the size limits; with the key id each came on."""
    odd = [None, True, False, -1, N, 2**64 - 1, -(2**63), math.nan, math.inf, -math.inf, 1e300,
           "x", b"\x00", [], [0.5], [0.5, 0.5, 0.5], {}, [[0.5, 0.5]], "run", 1.5]
    for _ in range(count):
        base = dict(rng.choice([VALID_POSE, VALID_TRUTH, VALID_COMMAND]))
        key_id = base.get("id", False)
        how = rng.randrange(8)
        if how == 0:
            base[rng.choice(list(base))] = rng.choice(odd)
        elif how == 1:
            base.pop(rng.choice(list(base)))
        elif how == 2 and "id" in base:
            base["id"] = key_id = rng.randint(-3, N + 3)
        elif how == 3 and "p" in base:
            base["p"] = [rng.uniform(-0.5, 1.5), rng.uniform(-0.5, 1.5)]
        elif how == 4:
            base["v"] = rng.choice([0, 1, SCHEMA + 1, True, "1", None])
        elif how == 5:
            base["pad"] = "x" * rng.choice([500, 1100, 5000, 70000])
        elif how == 6 and "id" in base:
            key_id = rng.choice([None, (base["id"] + 1) % N])
        if "p" in base and rng.random() < 0.3:  # a law's message with the pose: junk, too big or fine
            base["m"] = rng.choice([bytes(rng.randrange(256) for _ in range(rng.randint(1, 12))),
                                    bytes(MESSAGE_BYTES + 1), "not bytes",
                                    encode_message({"x": np.arange(3.0), "k": [1, "a"]}, MESSAGE_BYTES)])
        payload = msgpack.packb(base)
        if how == 7:
            data = bytearray(payload)
            for _ in range(rng.randint(1, 4)):
                op, i = rng.randrange(3), rng.randrange(len(data))
                if op == 0:
                    data[i] = rng.randrange(256)
                elif op == 1:
                    del data[i:]
                    if not data:
                        break
                else:
                    data[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 8)))
            payload = bytes(data)
        yield payload, key_id


def tally(count: int, seed: int = 0) -> dict[str, dict[str, int]]:
    """How each parser judged ``count`` mutants: kind -> "accepted" or a reason -> count."""
    out: dict[str, dict[str, int]] = {"pose": {}, "truth": {}, "cmd": {}}
    for payload, key_id in mutants(random.Random(seed), count):
        for kind, result in check_all(payload, key_id).items():
            verdict = result.value if isinstance(result, Refusal) else "accepted"
            out[kind][verdict] = out[kind].get(verdict, 0) + 1
    return out


def test_mutated_messages_are_refused_for_every_reason_and_never_raise():
    counts = tally(3000)
    commands = {Refusal.MALFORMED, Refusal.OVERSIZE, Refusal.VERSION}  # commands carry no id or pose
    judged = {"accepted", *(r.value for r in Refusal if r is not Refusal.CLOCK_GAP)}  # the receiver's
    assert set(counts["pose"]) == judged
    assert set(counts["truth"]) == judged - {Refusal.MESSAGE.value}  # telemetry carries no message
    assert set(counts["cmd"]) == {"accepted", *(r.value for r in commands)}


def truth_args(**kw):
    args = dict(robot_id=2, seq=5, sent_at=3.25, pos=np.array([0.1, 0.2]),
                u=np.array([-0.5, 0.25]), mode="run", pid=4242, neighbors=np.array([0, 1, 9]),
                counters={"sent": np.int64(12), "delivered": 10, "delay_sum": np.float64(0.5)})
    args.update(kw)
    return args


def test_truth_round_trip():
    t = decode_truth(encode_truth(**truth_args()), N)
    assert t == Truth(2, 5, 3.25, (0.1, 0.2), (-0.5, 0.25), "run", 4242, (0, 1, 9),
                      {"sent": 12, "delivered": 10, "delay_sum": 0.5})
    assert type(t.counters["sent"]) is int
    part = decode_truth(encode_truth(**truth_args(counters={"sent": 13}, counters_full=False)), N)
    assert part.counters == {"sent": 13} and part.counters_full is False and t.counters_full is True


def test_truth_counters_of_any_numpy_number_arrive_as_python_numbers():
    counters = {"a": np.uint16(7), "b": np.float32(0.5), "c": np.int8(-3)}
    t = decode_truth(encode_truth(**truth_args(counters=counters)), N)
    assert t.counters == {"a": 7, "b": 0.5, "c": -3} and type(t.counters["b"]) is float
    with pytest.raises(TypeError, match="a counter must be a number, not a complex"):
        encode_truth(**truth_args(counters={"a": 1j}))


def test_truth_whose_counters_full_flag_is_not_a_bool_is_malformed():
    m = msgpack.unpackb(encode_truth(**truth_args(counters_full=False)))
    for flag in (0, "no", None):
        assert parse_truth(msgpack.packb({**m, "cf": flag}), N) is M


@pytest.mark.parametrize("kw, reason", [
    ({"mode": "dancing"}, M),
    ({"u": [math.nan, 0.0]}, M),
    ({"neighbors": [0, N]}, F),
    ({"robot_id": N}, F),
    ({"pid": -1}, M),
    ({"counters": {"x": math.inf}}, M),
    ({"pos": [0.0, math.nan]}, M),
    ({"pos": [0.0, 1.01]}, Refusal.OUTSIDE_Q),
    ({"pos": [0.0, 1.01], "mode": "dancing"}, M),  # a wrong type outranks the rest
])
def test_refused_truth_says_why(kw, reason):
    payload = encode_truth(**truth_args(**kw))
    assert parse_truth(payload, N) is reason and decode_truth(payload, N) is None
    assert parse_truth(encode_truth(**truth_args()), N, key_id=3) is Refusal.KEY_MISMATCH


def test_truth_may_be_large_but_bounded():
    many = {f"c{i}": i for i in range(2000)}
    assert decode_truth(encode_truth(**truth_args(counters=many)), N) is not None
    huge = {f"c{i}": i for i in range(20000)}
    assert parse_truth(encode_truth(**truth_args(counters=huge)), N) is Refusal.OVERSIZE
    assert decode_pose(encode_truth(**truth_args()), N) == Pose(2, 5, 3.25, (0.1, 0.2))


def test_command_round_trip_and_validation():
    assert decode_command(encode_command("crash", 12.5, robot=3)) == \
        {"v": SCHEMA, "cmd": "crash", "t": 12.5, "robot": 3}
    for cmd in ("start", "stop", "crash", "freeze", "silent", "resume"):
        assert decode_command(encode_command(cmd, 0.0))["cmd"] == cmd
    with pytest.raises(ValueError):
        encode_command("explode", 0.0)
    with pytest.raises(ValueError):
        encode_command("stop", 0.0, v=2)
    assert parse_command(msgpack.packb({"v": SCHEMA, "cmd": "explode", "t": 0.0})) is M
    assert parse_command(msgpack.packb({"v": SCHEMA, "cmd": "stop", "t": math.nan})) is M
    assert parse_command(msgpack.packb({"v": SCHEMA, "cmd": ["stop"], "t": 0.0})) is M
    assert parse_command(msgpack.packb({"v": 1, "cmd": "stop", "t": 0.0})) is V
    assert parse_command(encode_command("stop", 0.0, pad="x" * 5000)) is O
    assert decode_command(encode_pose(1, 1, 1.0, (0.0, 0.0))) is None


# ---- a relay's deliveries to one robot (netmodel.relay) -----------------------------------

from swarm_emulator.netmodel.wire import encode_deliveries, parse_deliveries  # noqa: E402

COUNTS = (3, 2, 1, 0, 4, 7)


def deliveries(poses, available=None) -> bytes:
    """``poses`` as a relay's message, each available at its sending (1.0 for a sending time
    that is not finite) unless ``available`` says."""
    ids, seqs, t = (np.array([getattr(q, f) for q in poses], dtype) for f, dtype in
                    (("id", np.int64), ("seq", np.int64), ("t", float)))
    p = np.array([q.p for q in poses], float).reshape(-1, 2)
    return encode_deliveries(7.5, ids, seqs, t, p, np.where(np.isfinite(t), t, 1.0) if available is None
                             else available, COUNTS)


def test_a_relays_message_carries_headings_and_drops_bad_ones():
    poses = [Pose(1, 5, 2.0, (0.25, 0.5)), Pose(4, 6, 2.0, (0.5, 0.5)), Pose(6, 6, 2.0, (0.5, 0.5))]
    ids, seqs, t = np.array([1, 4, 6]), np.array([5, 6, 6]), np.full(3, 2.0)
    p = np.array([q.p for q in poses])
    raw = encode_deliveries(7.5, ids, seqs, t, p, np.ones(3), COUNTS, headings=np.array([0.5, math.nan, 4.0]))
    msg, refused = parse_deliveries(raw, N)
    assert msg.poses.ids.tolist() == [1, 4] and refused == {Refusal.MALFORMED: 1}  # 4 rad: junk
    assert msg.headings[0] == 0.5 and math.isnan(msg.headings[1])
    points = encode_deliveries(7.5, ids, seqs, t, p, np.ones(3), COUNTS, headings=np.full(3, math.nan))
    assert parse_deliveries(points, N)[0].headings is None and len(points) < len(raw)
    cols = msgpack.unpackb(raw)
    assert parsed(msgpack.packb({**cols, "h": b"\x00" * 7})) == Refusal.MALFORMED


def parsed(payload):
    """parse_deliveries as (poses, refused), or the whole message's refusal."""
    got = parse_deliveries(payload, N)
    return got if isinstance(got, Refusal) else (got[0].poses, got[1])


def test_a_relays_message_round_trips_and_drops_only_the_bad_entries():
    good = [Pose(1, 5, 2.0, (0.25, 0.5)), Pose(4, 6, 2.001, (1.0, 0.0))]
    msg, refused = parse_deliveries(deliveries(good, np.array([2.5, 2.6])), N)
    assert refused == {} and (msg.tick, msg.counts) == (7.5, COUNTS)
    assert msg.poses.ids.tolist() == [1, 4] and msg.poses.seqs.tolist() == [5, 6]
    assert msg.poses.t.tolist() == [2.0, 2.001] and msg.poses.p.tolist() == [[0.25, 0.5], [1.0, 0.0]]
    assert msg.available.tolist() == [2.5, 2.6]
    bad = [Pose(N, 1, 2.0, (0.5, 0.5)), Pose(2, -1, 2.0, (0.5, 0.5)), Pose(3, 1, math.nan, (0.5, 0.5)),
           Pose(5, 1, 2.0, (0.5, math.inf)), Pose(6, 1, 2.0, (1.0 + 2 * Q_MARGIN, 0.5))]
    batch, refused = parsed(deliveries(good + bad))
    assert batch.ids.tolist() == [1, 4]
    assert refused == {Refusal.FOREIGN_ID: 1, Refusal.MALFORMED: 3, Refusal.OUTSIDE_Q: 1}


def test_a_relays_message_of_the_wrong_shape_is_refused_whole():
    cols = msgpack.unpackb(deliveries([Pose(1, 5, 2.0, (0.25, 0.5))]))
    for change in ({"n": 2}, {"n": -1}, {"n": True}, {"id": b"\x00"}, {"p": "text"}, {"t": None}):
        assert parsed(msgpack.packb({**cols, **change})) == Refusal.MALFORMED, change
    assert parsed(msgpack.packb({**cols, "v": 1})) == Refusal.VERSION
    assert parsed(b"x" * 300_000) == Refusal.OVERSIZE
    with pytest.raises(ValueError, match="at most"):
        deliveries([Pose(1, 1, 0.0, (0.5, 0.5))] * 5000)


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.binary(max_size=600), messages.map(msgpack.packb),
                 st.dictionaries(st.sampled_from(["v", "n", "id", "seq", "t", "p", "tick", "c", "avail", "h"]),
                                 st.one_of(st.integers(-2, 3), st.binary(max_size=40)),
                                 max_size=9).map(msgpack.packb)))
def test_parse_deliveries_never_raises(payload):
    got, few = parsed(payload), parse_few_deliveries(payload, N)
    if few is not None:  # the usual message in scalars: one parse_deliveries takes whole, the same
        msg, refused = parse_deliveries(payload, N)
        assert not refused and (few.tick, few.counts) == (msg.tick, list(msg.counts))
        assert (few.ids, few.seqs, few.t, few.xy, few.available) == tuple(tuple(a.ravel().tolist()) for a in (
            msg.poses.ids, msg.poses.seqs, msg.poses.t, msg.poses.p, msg.available))
    if isinstance(got, Refusal):
        return
    batch, refused = got  # what is kept is trustworthy, what is refused is counted by reason
    assert len(batch.ids) == len(batch.seqs) == len(batch.t) == len(batch.p)
    assert ((batch.ids >= 0) & (batch.ids < N)).all() and (batch.seqs >= 0).all()
    assert np.isfinite(batch.t).all() and (np.abs(batch.p - 0.5) <= 0.5 + Q_MARGIN).all()
    assert all(isinstance(r, Refusal) and c > 0 for r, c in refused.items())


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.integers(-3, N + 3), st.integers(-2, 2**40),
                          st.floats(allow_nan=True, allow_infinity=True),
                          st.floats(-0.1, 1.1), st.floats(-0.1, 1.1)), max_size=30))
def test_a_relays_message_keeps_exactly_the_entries_parse_pose_accepts(entries):
    poses = [Pose(i, s, t, (x, y)) for i, s, t, x, y in entries]
    batch, refused = parsed(deliveries(poses))
    one_by_one = [parse_pose(msgpack.packb({"v": SCHEMA, "id": q.id, "seq": q.seq, "t": q.t,
                                            "p": list(q.p)}), N) for q in poses]
    kept = [q for q in one_by_one if not isinstance(q, Refusal)]
    assert batch.ids.tolist() == [q.id for q in kept] and batch.seqs.tolist() == [q.seq for q in kept]
    assert batch.p.tolist() == [list(q.p) for q in kept]
    reasons = {}
    for q in one_by_one:
        if isinstance(q, Refusal):
            reasons[q] = reasons.get(q, 0) + 1
    assert refused == reasons


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.integers(-1, N), st.integers(-1, 9), st.floats(-1, 1), st.floats(-0.1, 1.1),
                          st.one_of(st.floats(0, 2), st.just(math.inf), st.just(math.nan), st.just(1e300))),
                max_size=6))
def test_a_relays_deliveries_keep_the_entries_a_pose_would_pass_available_near_their_sending(entries):
    poses = [Pose(*e[:3], (e[3], 0.5)) for e in entries]
    msg, refused = parse_deliveries(deliveries(poses, np.array([e[4] for e in entries], float)), N)
    alone = [parse_pose(encode_pose(q.id, q.seq, q.t, q.p), N) for q in poses]
    near = [abs(e[4] - e[2]) <= MAX_CLOCK_GAP_S for e in entries]  # finite, and within a clock gap
    kept = [e for e, q, ok in zip(entries, alone, near) if not isinstance(q, Refusal) and ok]
    assert (msg.tick, msg.counts) == (7.5, COUNTS)
    assert msg.poses.ids.tolist() == [e[0] for e in kept] and msg.available.tolist() == [e[4] for e in kept]
    # each refused as a pose would be, and a pose that passes available far from it malformed
    reasons = {}
    for q, ok in zip(alone, near):
        reason = q if isinstance(q, Refusal) else None if ok else Refusal.MALFORMED
        if reason is not None:
            reasons[reason] = reasons.get(reason, 0) + 1
    assert refused == reasons


@pytest.mark.parametrize("change", [{"tick": math.nan}, {"tick": "now"}, {"c": [1, 2, 3]}, {"c": [1, 2, 3, 4, -5, 0]},
                                    {"c": [True, 0, 0, 0, 0, 0]}, {"avail": b"\x00" * 3}])
def test_a_relays_message_with_a_bad_header_is_refused_whole(change):
    good = msgpack.unpackb(encode_deliveries(1.0, np.array([1]), np.array([2]), np.array([1.0]),
                                             np.array([[0.5, 0.5]]), np.array([1.0]), (1, 0, 0, 0, 0, 1)))
    assert not isinstance(parse_deliveries(msgpack.packb(good), N), Refusal)
    assert parse_deliveries(msgpack.packb({**good, **change}), N) == Refusal.MALFORMED
