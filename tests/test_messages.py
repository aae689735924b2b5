"""A law's own messages (``message(view)``, ``View.neighbour_messages``): on the wire, through
the network model of both backends and the relay, counted, and refused when they are junk."""

import time
import types
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm_emulator.experiments import config
from swarm_emulator.experiments.run import sim
from swarm_emulator.netmodel import session, wire
from swarm_emulator.supervisor.records import read_events, read_trajectories
from helpers import refused_by_reason, wait_listening

HERE = Path(__file__).parent

# ---- the wire --------------------------------------------------------------------------------

scalars = st.one_of(st.none(), st.booleans(), st.integers(-2**63, 2**64 - 1),
                    st.floats(allow_nan=False), st.text(max_size=8), st.binary(max_size=8))
arrays = st.one_of(
    st.builds(lambda v: np.array(v, dtype=np.float64), st.lists(st.floats(allow_nan=False), max_size=6)),
    st.builds(lambda v: np.array(v, dtype=np.int32).reshape(-1, 1), st.lists(st.integers(-9, 9), max_size=6)),
    st.builds(lambda v: np.array(v, dtype=bool), st.lists(st.booleans(), max_size=6)))
messages = st.recursive(st.one_of(scalars, arrays),
                        lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                st.dictionaries(st.text(max_size=4), inner, max_size=4)),
                        max_leaves=12)


def same(sent, got) -> bool:
    """Whether ``got`` is ``sent`` as it arrives: lists as tuples, maps read-only, arrays of the
    same dtype and shape, read-only."""
    if isinstance(sent, np.ndarray):
        return isinstance(got, np.ndarray) and got.dtype == sent.dtype and got.shape == sent.shape \
            and np.array_equal(got, sent) and not got.flags.writeable
    if isinstance(sent, list):
        return isinstance(got, tuple) and len(got) == len(sent) and all(map(same, sent, got))
    if isinstance(sent, dict):
        return isinstance(got, types.MappingProxyType) and got.keys() == sent.keys() and \
            all(same(sent[k], got[k]) for k in sent)
    return type(got) is type(sent) and got == sent


@given(messages)
def test_a_message_arrives_as_it_was_sent_but_immutable(message):
    raw = wire.encode_message(message, 1 << 20)
    pose = wire.parse_pose(wire.encode_pose(3, 7, 1.5, (0.2, 0.4), raw), 5, message_bytes=1 << 20)
    assert pose.message == raw and same(message, wire.decode_message(pose.message))


@pytest.mark.parametrize("message, why", [
    ({1: "a"}, "a map key that is not a string"),
    ({"s": {1, 2}}, "msgpack cannot carry a set"),
    (np.array(["a"]), "an array of dtype <U1"),
    (np.array([1 + 2j]), "an array of dtype complex128"),
    (2 ** 70, "an integer beyond 64 bits"),
    (bytes(101), "103 bytes, more than network.max_message_bytes = 100"),  # its msgpack header too
])
def test_what_cannot_travel_is_one_error_naming_why(message, why):
    with pytest.raises(wire.MessageError, match=why):
        wire.encode_message(message, 100)


@settings(max_examples=300)
@given(st.binary(max_size=64))
def test_junk_messages_are_refused_by_reason_never_raised(junk):
    got = wire.decode_message(junk)
    assert got is wire.Refusal.MESSAGE or got is None or isinstance(
        got, (bool, int, float, str, bytes, tuple, types.MappingProxyType, np.ndarray))


def test_a_decoded_array_cannot_claim_more_bytes_than_it_has_nor_a_foreign_type():
    lying = msgpack.ExtType(wire.ARRAY_EXT, msgpack.packb(["<f8", [4], bytes(16)]))
    objects = msgpack.ExtType(wire.ARRAY_EXT, msgpack.packb(["|O", [1], bytes(8)]))
    other = msgpack.ExtType(9, b"")
    for bad in (lying, objects, other, {"k": other}):
        assert wire.decode_message(msgpack.packb(bad)) is wire.Refusal.MESSAGE


def test_a_pose_s_message_is_refused_with_the_pose_when_too_large_or_not_bytes():
    pose = wire.encode_pose(1, 1, 0.0, (0.5, 0.5), bytes(200))
    assert wire.parse_pose(pose, 3, message_bytes=100) is wire.Refusal.OVERSIZE
    assert wire.parse_pose(pose, 3) is wire.Refusal.OVERSIZE  # a run whose laws send none
    odd = msgpack.packb({"v": wire.SCHEMA, "id": 1, "seq": 1, "t": 0.0, "p": [0.5, 0.5], "m": "text"})
    assert wire.parse_pose(odd, 3, message_bytes=100) is wire.Refusal.MALFORMED


def test_deliveries_carry_each_pose_s_message_and_refuse_a_misaligned_list():
    ids, seqs = np.array([0, 2]), np.array([5, 6])
    t, p, avail = np.array([1.0, 1.1]), np.array([[0.1, 0.1], [0.9, 0.9]]), np.array([1.0, 1.1])
    raw = wire.encode_deliveries(2.0, ids, seqs, t, p, avail, (1, 0, 0, 0, 0, 2), [b"\x01", None])
    msg, refused = wire.parse_deliveries(raw, 3, 16)
    assert list(msg.messages) == [b"\x01", None] and refused == {}
    big = wire.encode_deliveries(2.0, ids, seqs, t, p, avail, (1, 0, 0, 0, 0, 2), [bytes(20), b"\x02"])
    msg, refused = wire.parse_deliveries(big, 3, 16)
    assert msg.poses.ids.tolist() == [2] and list(msg.messages) == [b"\x02"] and refused == {wire.Refusal.OVERSIZE: 1}
    m = msgpack.unpackb(raw)
    m["m"] = [b"\x01"]
    assert wire.parse_deliveries(msgpack.packb(m), 3, 16) is wire.Refusal.MALFORMED
    silent = wire.encode_deliveries(2.0, ids, seqs, t, p, avail, (1, 0, 0, 0, 0, 2), [None, None])
    assert wire.parse_deliveries(silent, 3, 16)[0].messages is None and len(silent) < len(raw)


# ---- a law that must learn by messages what no robot of its own sees -------------------------

LINE = [[0.1 + 0.2 * i, 0.5] for i in range(5)]  # range 0.25: each hears only the next ones


def gather(*overrides):
    return config.load(None, ['control.law="lawbook:Gather"', "swarm.n_robots=5", f"swarm.initial={LINE}",
                              "run.duration_s=12", "run.tolerance=0.02", "environment.resolution=20",
                              *overrides])


@pytest.mark.parametrize("network", [["network.range=0.25"], ["network.loss=0.3", "network.latency_ms=30"]],
                         ids=["news-over-four-hops", "lossy-full"])
def test_a_law_learns_over_several_hops_what_only_messages_carry(tmp_path, network, lawbook_on_path):
    summary = sim.simulate(gather(*network), tmp_path)
    assert summary["converged"] and sum(summary["law_errors"].values()) == 0
    final = np.array(list(summary["final_positions"].values()))
    assert np.abs(final - LINE[4]).max() < 0.03  # every robot where robot 4 stood
    assert summary["message_bytes"] > 0 and summary["message_bytes_per_robot_s"] == pytest.approx(
        summary["message_bytes"] / 5 / summary["t_end"])


def test_without_messages_the_news_never_leaves_the_leader_s_neighbours(tmp_path, lawbook_on_path):
    summary = sim.simulate(gather("network.range=0.25", "control.params.talk=false"), tmp_path)
    assert not summary["converged"] and summary["message_bytes"] == 0
    path = read_trajectories(tmp_path / "trajectories.csv")
    assert all(np.allclose(path[i][:, 1:], LINE[i]) for i in range(3))  # never heard of robot 4
    assert np.allclose(path[3][-1, 1:], LINE[4], atol=0.03)  # which its neighbour 3 went to


def test_the_simulator_s_bulk_hand_over_gives_what_each_pose_on_its_own_gives(tmp_path, lawbook_on_path):
    for network in (["network.range=0.25"], ["network.range=0.25", "network.loss=0.2"]):
        cfg = gather(*network)
        bulk, alone = tmp_path / f"bulk{len(network)}", tmp_path / f"alone{len(network)}"
        bulk.mkdir(), alone.mkdir()
        sim.simulate(cfg, bulk)
        sim.simulate(cfg, alone, bulk=False)
        assert (bulk / "trajectories.csv").read_bytes() == (alone / "trajectories.csv").read_bytes()


@pytest.mark.parametrize("kind, size, error", [("bytes", 20000, "more than network.max_message_bytes"),
                                               ("set", 0, "msgpack cannot carry a set")])
def test_a_message_that_cannot_travel_is_counted_and_the_pose_goes_alone(tmp_path, lawbook_on_path,
                                                                        kind, size, error):
    cfg = config.load(None, ['control.law="lawbook:Chatty"', "swarm.n_robots=3", "run.duration_s=2",
                             f"control.params.bytes={size}", f'control.params.kind="{kind}"',
                             "environment.resolution=20"])
    summary = sim.simulate(cfg, tmp_path)
    assert summary["law_errors"]["message"] >= 3 * 15 and summary["message_bytes"] == 0
    assert summary["delivered"] > 0  # the poses went on
    errors = [e for e in read_events(tmp_path / "events.jsonl") if e["event"] == "law_error"]
    assert sorted((e["robot"], e["kind"]) for e in errors) == [(i, "message") for i in range(3)]
    log = (tmp_path / "logs" / "robot-0.log").read_text()
    assert error in log and log.count("not sent") == 1


# ---- robot processes --------------------------------------------------------------------------


@pytest.mark.integration
def test_robot_processes_learn_over_hops_what_only_messages_carry(swarm, lawbook_on_path):
    run = swarm(gather("network.range=0.25", "run.duration_s=20"), relay=False).result(timeout=120)
    s = run.summary
    assert s["converged"] and s["alive"] == list(range(5)) and sum(s["law_errors"].values()) == 0
    final = np.array(list(s["final_positions"].values()))
    assert np.abs(final - LINE[4]).max() < 0.03
    assert s["message_bytes"] > 0 and s["malformed"] == 0
    # and their reports reach the supervisor's records (tests/test_reports.py has the rest)
    assert {"law.distance", "law.age"} <= set(run.trajectories.columns)
    assert s["law_final"]["distance"] < 0.03 and run.metrics["law.distance.max"].iloc[-1] < 0.03


@pytest.mark.integration
def test_relayed_over_a_lossy_network_junk_and_oversized_messages_change_nothing(swarm, lawbook_on_path):
    run = swarm(gather("network.loss=0.3", "network.latency_ms=30", "run.duration_s=12"), relay=True)
    keys = session.Keys(run.run_id)
    with zenoh.open(session.config("client", connect=[run.endpoint])) as z:
        wait_listening(z, keys, 5)
        # the relay offers a pose only to robots it has heard (it decides each one's range at
        # its latest pose): once the supervisor samples, every robot has published
        run.wait_samples(1, timeout=60)
        now = time.time()
        junk = [b"\xc1", msgpack.packb(msgpack.ExtType(9, b"x")), msgpack.packb({1: 2}),
                msgpack.packb(msgpack.ExtType(wire.ARRAY_EXT, msgpack.packb(["<f8", [9], b""])))]
        for k, m in enumerate(junk):  # a valid pose of robot 1's, newer than its own, far away
            z.put(keys.pose(1), wire.encode_pose(1, 10**6 + k, now, (0.9, 0.1), m))
        z.put(keys.pose(1), wire.encode_pose(1, 10**6 + 9, now, (0.9, 0.1), bytes(20000)))
    s = run.result(timeout=120).summary
    assert s["converged"] and s["alive"] == list(range(5)) and sum(s["law_errors"].values()) == 0
    assert np.abs(np.array(list(s["final_positions"].values())) - LINE[4]).max() < 0.03
    assert s["message_bytes"] > 0
    # the relay refuses the oversized pose itself, and forwards the others as it would any pose
    # (their messages are bytes it never reads): each robot it delivers one to refuses it
    refused = refused_by_reason(s)["pose"]
    assert refused.keys() == {"message", "oversize"} and refused["oversize"] == 1
    assert 1 <= refused["message"] <= 4 * len(junk)


@pytest.fixture
def lawbook_on_path(monkeypatch):
    monkeypatch.syspath_prepend(str(HERE))
    monkeypatch.setenv("PYTHONPATH", str(HERE))  # and robot processes
