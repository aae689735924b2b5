"""Wire format: round trips, and decoders that return None, never raise, on hostile input."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm_emulator.netmodel.wire import (
    MAX_BYTES,
    SCHEMA,
    Pose,
    Truth,
    decode_command,
    decode_pose,
    decode_truth,
    encode_command,
    encode_pose,
    encode_truth,
)

N = 10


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


@pytest.mark.parametrize("payload", [
    pose_map(p=[math.nan, 0.5]),
    pose_map(p=[0.5, math.inf]),
    pose_map(t=math.nan),
    pose_map(t=-math.inf),
    pose_map(id=N),
    pose_map(id=-1),
    pose_map(id=True),
    pose_map(id=3.0),
    pose_map(seq=-1),
    pose_map(seq=False),
    pose_map(v=2),
    pose_map(v=True),
    pose_map(p=[0.5]),
    pose_map(p=[0.5, 0.5, 0.5]),
    pose_map(p=[0.5, True]),
    pose_map(p="ab"),
    pose_map(t="1.5"),
    msgpack.packb({"id": 3, "seq": 7, "t": 1.5, "p": [0.25, 0.75]}),  # no version
    msgpack.packb([1, 3, 7, 1.5, [0.25, 0.75]]),  # not a map
    msgpack.packb({b"v": 1, b"id": 3, b"seq": 7, b"t": 1.5, b"p": [0.25, 0.75]}),  # bytes keys
    pose_map(pad="x" * MAX_BYTES),  # oversized
    pose_map()[:-1],  # truncated
    pose_map() + b"\x00",  # trailing data
    b"",
    b"\xc1",  # a reserved byte, never valid msgpack
    "a str, not bytes",
    None,
])
def test_malformed_pose_is_none(payload):
    assert decode_pose(payload, N) is None


def test_oversized_boundary():
    pad = "x" * 900
    ok = pose_map(pad=pad)
    body = len(ok) - len(pad)
    exact = pose_map(pad="x" * (MAX_BYTES - body))
    assert len(exact) == MAX_BYTES and decode_pose(exact, N) is not None
    assert decode_pose(pose_map(pad="x" * (MAX_BYTES - body + 1)), N) is None


json_like = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1)
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=8) | st.binary(max_size=8),
    lambda children: st.lists(children, max_size=4)
    | st.dictionaries(st.text(max_size=4) | st.sampled_from(["v", "id", "seq", "t", "p", "u",
                                                             "mode", "pid", "neighbors",
                                                             "counters", "cmd"]),
                      children, max_size=6),
    max_leaves=20,
)

pose_like = st.fixed_dictionaries(
    {"v": st.sampled_from([SCHEMA, 0, 2, True]), "id": json_like | st.integers(-2, N + 1),
     "seq": json_like | st.integers(-2, 100), "t": json_like,
     "p": json_like | st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=3)},
)


def decode_all(payload) -> None:
    for result in (decode_pose(payload, N), decode_truth(payload, N), decode_command(payload)):
        assert result is None or isinstance(result, (Pose, Truth, dict))


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2048))
def test_never_raises_on_bytes(payload):
    decode_all(payload)


@settings(max_examples=300, deadline=None)
@given(json_like | pose_like)
def test_never_raises_on_msgpack_objects(obj):
    decode_all(msgpack.packb(obj))


@settings(max_examples=200, deadline=None)
@given(pose_like)
def test_accepted_pose_is_valid(obj):
    pose = decode_pose(msgpack.packb(obj), N)
    if pose is not None:
        assert 0 <= pose.id < N and pose.seq >= 0 and type(pose.id) is int
        assert math.isfinite(pose.t) and all(math.isfinite(c) for c in pose.p)


def test_never_raises_on_msgpack_oddities():
    nested = b"\x91" * 5000 + b"\xc0"  # arrays nested deeper than the unpacker's stack
    ext = msgpack.packb(msgpack.ExtType(5, b"abc"))
    bad_timestamp = b"\xd7\xff" + b"\xff" * 8  # timestamp ext with nanoseconds out of range
    huge_len = b"\xdd\xff\xff\xff\xff"  # array header claiming 4 G elements
    for payload in (nested, ext, bad_timestamp, huge_len, msgpack.packb({"v": SCHEMA, 1: 2})):
        decode_all(payload)
        assert decode_pose(payload, N) is None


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


@pytest.mark.parametrize("kw", [
    {"mode": "dancing"},
    {"u": [math.nan, 0.0]},
    {"neighbors": [0, N]},
    {"pid": -1},
    {"counters": {"x": math.inf}},
    {"pos": [0.0, math.nan]},
])
def test_malformed_truth_is_none(kw):
    assert decode_truth(encode_truth(**truth_args(**kw)), N) is None


def test_truth_may_be_large_but_bounded():
    many = {f"c{i}": i for i in range(2000)}
    assert decode_truth(encode_truth(**truth_args(counters=many)), N) is not None
    huge = {f"c{i}": i for i in range(20000)}
    assert decode_truth(encode_truth(**truth_args(counters=huge)), N) is None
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
    assert decode_command(msgpack.packb({"v": SCHEMA, "cmd": "explode", "t": 0.0})) is None
    assert decode_command(msgpack.packb({"v": SCHEMA, "cmd": "stop", "t": math.nan})) is None
    assert decode_command(msgpack.packb({"v": SCHEMA, "cmd": ["stop"], "t": 0.0})) is None
    assert decode_command(encode_pose(1, 1, 1.0, (0.0, 0.0))) is None
