"""Network model: statistics of loss and delay, topology decisions, the receiver's queue."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm_emulator.netmodel.settings import NetworkConfig
from swarm_emulator.netmodel.delay import Constant, Exponential, Normal, Uniform, delay_from_config
from swarm_emulator.netmodel.link import Receiver, delay_mean_std, merge_counters
from swarm_emulator.netmodel.loss import Bernoulli, Distance, GilbertElliott, loss_from_config
from swarm_emulator.netmodel.topology import Disk, Full, Graph, KNearest, topology_from_config

Z = 3.3  # two-sided 99.9 % normal quantile is 3.29


def binomial_bound(p: float, n: int) -> float:
    return Z * math.sqrt(p * (1 - p) / n)


def drop_fraction(model, n: int, distance: float = 0.0, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.array([model.drops(rng, distance) for _ in range(n)])


# ---------------------------------------------------------------- loss


def test_bernoulli_rate():
    n = 20_000
    drops = drop_fraction(Bernoulli(0.3), n)
    assert abs(drops.mean() - 0.3) < binomial_bound(0.3, n)


def test_gilbert_elliott_rate_and_burst_length():
    p, b, n = 0.3, 5.0, 200_000
    drops = drop_fraction(GilbertElliott(p, b), n)
    # The indicator is a two-state Markov chain with eigenvalue lam = 1 - q - r; the variance of
    # its mean is p (1 - p) (1 + lam) / (1 - lam) / n.
    r = 1 / b
    q = p * r / (1 - p)
    lam = 1 - q - r
    sigma = math.sqrt(p * (1 - p) * (1 + lam) / (1 - lam) / n)
    assert abs(drops.mean() - p) < Z * sigma
    edges = np.diff(np.concatenate([[0], drops.astype(int), [0]]))
    bursts = np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)
    assert len(bursts) > 5000
    assert abs(bursts.mean() - b) < 0.1 * b


def test_gilbert_elliott_starts_stationary():
    # First-message state over many fresh links: bad with probability p.
    n, p = 20_000, 0.3
    rng = np.random.default_rng(2)
    first = np.array([GilbertElliott(p, 5.0).drops(rng, 0.0) for _ in range(n)])
    assert abs(first.mean() - p) < binomial_bound(p, n)


def test_gilbert_elliott_rejects_impossible_pair():
    with pytest.raises(ValueError, match="burst_length"):
        GilbertElliott(0.9, 4.0)  # would need P(good -> bad) = 2.25
    with pytest.raises(ValueError):
        loss_from_config(NetworkConfig(loss=0.9, loss_model="gilbert_elliott", burst_length=4.0))


def test_distance_loss_matches_formula():
    model, n = Distance(0.1, 0.5), 20_000
    for d in (0.0, 0.5):
        expected = 1 - 0.9 * math.exp(-d / 0.5)
        assert model.probability(d) == pytest.approx(expected)
        frac = drop_fraction(model, n, distance=d).mean()
        assert abs(frac - expected) < binomial_bound(expected, n)


def test_loss_factory_gives_fresh_instances():
    make = loss_from_config(NetworkConfig(loss=0.3, loss_model="gilbert_elliott", burst_length=5))
    a, b = make(), make()
    a.drops(np.random.default_rng(0), 0.0)
    assert a is not b and b.bad is None


# ---------------------------------------------------------------- delay


def test_normal_delay_moments():
    n, mu, sd = 20_000, 0.05, 0.01
    rng = np.random.default_rng(3)
    x = np.array([Normal(mu, sd).sample(rng) for _ in range(n)])
    assert abs(x.mean() - mu) < Z * sd / math.sqrt(n)
    assert abs(x.std() - sd) < Z * sd / math.sqrt(2 * n)


def test_truncated_normal_mean_is_documented_mean():
    n, sd = 20_000, 0.01
    model = Normal(0.0, sd)  # half-normal: mean sd * sqrt(2 / pi)
    assert model.mean == pytest.approx(sd * math.sqrt(2 / math.pi))
    rng = np.random.default_rng(4)
    x = np.array([model.sample(rng) for _ in range(n)])
    assert x.min() >= 0
    assert abs(x.mean() - model.mean) < Z * sd / math.sqrt(n)


def test_exponential_mean():
    n, lat, jit = 20_000, 0.02, 0.01
    rng = np.random.default_rng(5)
    x = np.array([Exponential(lat, jit).sample(rng) for _ in range(n)])
    assert Exponential(lat, jit).mean == pytest.approx(lat + jit)
    assert abs(x.mean() - (lat + jit)) < Z * jit / math.sqrt(n)
    assert x.min() >= lat


def test_uniform_bounds():
    rng = np.random.default_rng(6)
    x = np.array([Uniform(0.05, 0.01).sample(rng) for _ in range(2000)])
    assert 0.04 <= x.min() and x.max() <= 0.06
    low = Uniform(0.005, 0.01)
    y = np.array([low.sample(rng) for _ in range(2000)])
    assert low.low == 0.0 and y.min() >= 0 and y.max() <= 0.015
    assert low.mean == pytest.approx(0.0075)


@settings(max_examples=60, deadline=None)
@given(latency=st.floats(0, 1), jitter=st.floats(0, 1), seed=st.integers(0, 2**32 - 1))
def test_delays_never_negative(latency, jitter, seed):
    rng = np.random.default_rng(seed)
    for model in (Constant(latency), Normal(latency, jitter), Uniform(latency, jitter),
                  Exponential(latency, jitter)):
        assert all(model.sample(rng) >= 0 for _ in range(30))


def test_delay_factory_units_and_choice():
    assert delay_from_config(NetworkConfig(latency_ms=50)) == Constant(0.05)
    assert delay_from_config(NetworkConfig(latency_ms=50, jitter_ms=10, jitter="uniform")) == \
        Uniform(0.05, 0.01)
    assert isinstance(delay_from_config(NetworkConfig(jitter_ms=1)), Normal)
    assert isinstance(delay_from_config(NetworkConfig(jitter_ms=1, jitter="exponential")),
                      Exponential)


# ---------------------------------------------------------------- topology


O = np.zeros(2)


def test_disk_inclusive_and_unlimited():
    assert Disk(0.3).admits(0, 1, O, np.array([0.3, 0.0]), {})
    assert not Disk(0.3).admits(0, 1, O, np.array([0.3, 1e-6]), {})
    assert Disk(None).admits(0, 1, O, np.array([100.0, 100.0]), {})
    assert Full().admits(0, 1, O, np.array([100.0, 100.0]), {})


def test_knearest_ranks_known_and_breaks_ties_by_id():
    known = {0: O, 1: (0.1, 0.0), 2: (0.0, 0.2), 3: (0.2, 0.0), 4: (0.5, 0.0)}
    top = KNearest(2)
    admitted = [j for j in (1, 2, 3, 4) if top.admits(0, j, O, known[j], known)]
    assert admitted == [1, 2]  # 2 and 3 tie at 0.2, the lower id wins
    assert KNearest(3).admits(0, 3, O, known[3], known)
    # The message's own position overrides the known one: robot 4 moved next to us.
    assert top.admits(0, 4, O, (0.01, 0.0), known)


def test_graph_is_undirected():
    g = Graph([(0, 1), (2, 1)])
    assert g.admits(1, 0, O, O, {}) and g.admits(0, 1, O, O, {})
    assert g.admits(1, 2, O, O, {}) and g.admits(2, 1, O, O, {})
    assert not g.admits(0, 2, O, O, {})


def test_topology_factory():
    assert topology_from_config(NetworkConfig()) == Disk(None)
    assert topology_from_config(NetworkConfig(range=0.3)) == Disk(0.3)
    assert topology_from_config(NetworkConfig(topology="full")) == Full()
    assert topology_from_config(NetworkConfig(topology="knn", k=4)) == KNearest(4)
    assert topology_from_config(NetworkConfig(topology="graph", edges=((1, 0),))) == Graph([(0, 1)])


# ---------------------------------------------------------------- receiver


def net(**kw) -> NetworkConfig:
    return dataclasses.replace(NetworkConfig(topology="full"), **kw)


def balanced(c: dict) -> bool:
    return c["received"] == c["delivered"] + c["dropped_loss"] + c["dropped_range"] + c["queued"]


def test_latency_holds_message_until_due():
    rx = Receiver(0, 3, seed=0, net=net(latency_ms=50))
    t = 10.0
    assert rx.offer(0, 0, t, O, O, now=t) == "self"
    assert rx.offer(1, 0, t, (0.5, 0.5), O, now=t) == "queued"
    assert rx.next_release() == t + 0.05
    assert rx.release(t + 0.0499) == []
    (msg,) = rx.release(t + 0.05)
    assert (msg.sender, msg.seq, msg.sent_at, msg.position) == (1, 0, t, (0.5, 0.5))
    assert msg.release_time == t + 0.05
    assert rx.release(t + 1) == []
    c = rx.counters()
    assert c["received"] == 1 and c["delivered"] == 1 and c["queued"] == 0
    assert c["delay_n"] == 1 and c["delay_min"] == c["delay_max"] == pytest.approx(0.05)


def test_measured_delay_includes_poll_granularity():
    rx = Receiver(0, 2, seed=0, net=net(latency_ms=50))
    for k in range(10):
        rx.offer(1, k, k * 0.1, O, O, now=k * 0.1)
    for k in range(10):
        rx.release(k * 0.1 + 0.08)  # polled 30 ms late every time
    mean, std = delay_mean_std(rx.counters())
    assert mean == pytest.approx(0.08) and std == pytest.approx(0.0, abs=1e-9)


@settings(max_examples=50, deadline=None)
@given(gaps=st.lists(st.floats(0, 0.05), min_size=2, max_size=60),
       polls=st.lists(st.floats(0, 0.2), min_size=1, max_size=20),
       seed=st.integers(0, 2**32 - 1))
def test_no_reorder_keeps_each_link_in_order(gaps, polls, seed):
    rx = Receiver(0, 3, seed=seed, net=net(latency_ms=20, jitter_ms=30, jitter="exponential",
                                          reorder=False))
    t, out, poll_times = 0.0, [], iter(np.cumsum(polls))
    next_poll = next(poll_times, math.inf)
    for seq, gap in enumerate(gaps):
        t += gap
        while next_poll <= t:
            out += rx.release(next_poll)
            next_poll = next(poll_times, math.inf)
        for sender in (1, 2):
            rx.offer(sender, seq, t, O, O, now=t)
    out += rx.release(math.inf)
    for sender in (1, 2):
        mine = [m for m in out if m.sender == sender]
        assert [m.seq for m in mine] == list(range(len(gaps)))
        assert all(a.release_time <= b.release_time for a, b in zip(mine, mine[1:]))
    assert rx.counters()["reordered"] == 0


def test_reorder_true_does_reorder_with_jitter():
    rx = Receiver(0, 2, seed=0, net=net(latency_ms=20, jitter_ms=30, jitter="exponential"))
    for seq in range(200):
        rx.offer(1, seq, seq * 0.01, O, O, now=seq * 0.01)
    out = rx.release(math.inf)
    assert len(out) == 200
    assert [m.release_time for m in out] == sorted(m.release_time for m in out)
    assert rx.counters()["reordered"] > 0


@settings(max_examples=100, deadline=None)
@given(x=st.floats(-1, 1), y=st.floats(-1, 1))
def test_disk_range_drops_exactly_outside(x, y):
    rx = Receiver(0, 2, seed=0, net=net(topology="disk", range=0.3, loss=0.5))
    own = np.array([0.5, 0.5])
    sender = own + (x, y)
    decision = rx.offer(1, 0, 0.0, sender, own, now=0.0)
    outside = math.hypot(sender[0] - own[0], sender[1] - own[1]) > 0.3
    assert (decision == "range") == outside
    c = rx.counters()
    assert c["dropped_range"] == int(outside)
    assert c["dropped_loss"] + c["queued"] == int(not outside)


def taken(rx: Receiver, offers: list[tuple[int, float]], now: float) -> list[int]:
    """Offer poses (sender, x) sent at ``now`` to a receiver at the origin, release them at
    once: the senders delivered."""
    for sender, x in offers:
        rx.offer(sender, int(now * 1000), now, (x, 0.0), O, now=now)
    return [m.sender for m in rx.release(now, O)]


def test_knearest_receiver_ranks_released_positions_and_forgets_silent_robots():
    rx = Receiver(0, 5, seed=0, net=net(topology="knn", k=2, staleness_s=1.0))
    assert taken(rx, [(1, 0.1), (2, 0.2), (3, 0.3)], 0.0) == [1, 2]  # 3: 1 and 2 are nearer
    assert rx.counters()["dropped_range"] == 1
    assert taken(rx, [(4, 0.05), (2, 0.2)], 0.1) == [4]  # now 4 and 1 are nearer than 2
    # Robots 1, 2 and 4 fall silent; after staleness they no longer hold the k slots.
    assert taken(rx, [(3, 0.3)], 0.5) == []
    assert taken(rx, [(3, 0.3)], 2.0) == [3]
    assert balanced(rx.counters())


def test_knearest_ranks_only_by_poses_received():
    # Robot 1 is nearest, but its pose is lost: robot 0 never learnt where it is, so robot 2's
    # pose, the nearest it did receive, is taken (it was refused when lost poses counted).
    for seed in range(50):
        rx = Receiver(0, 3, seed=seed, net=net(topology="knn", k=1, loss=0.5, staleness_s=100))
        if rx.offer(1, 0, 0.0, (0.1, 0.0), O, now=0.0) == "loss":
            break
    assert rx.release(0.0, O) == []
    for seq in range(20):  # each of robot 2's poses that is not lost is taken
        decision = rx.offer(2, seq, 0.1 * seq, (0.2, 0.0), O, now=0.1 * seq)
        assert len(rx.release(0.1 * seq, O)) == (decision == "queued")
    assert rx.counters()["dropped_range"] == 0 < rx.counters()["delivered"]


def link_trace(loss: float, loss_model: str = "bernoulli", seed: int = 3):
    """Release time by seq, or None if lost, of 300 poses on one jittered link."""
    rx = Receiver(0, 2, seed=seed, net=net(loss=loss, loss_model=loss_model, latency_ms=20,
                                           jitter_ms=10))
    out = {}
    for seq in range(300):
        out[seq] = None if rx.offer(1, seq, 0.1 * seq, O, O, now=0.1 * seq) == "loss" else -1
    for m in rx.release(math.inf):
        out[m.seq] = m.release_time
    return out


def test_a_loss_sweep_shares_its_delay_draws_and_nests_its_losses():
    # The delay of a link's k-th admitted pose is drawn whether it is lost or not, from a stream
    # of its own: the poses delivered under loss have the very delays of the loss-free run.
    ideal = link_trace(0.0)
    assert None not in ideal.values()
    for loss, model in ((0.3, "bernoulli"), (0.6, "bernoulli"), (0.3, "gilbert_elliott")):
        lossy = link_trace(loss, model)
        kept = {k: v for k, v in lossy.items() if v is not None}
        assert 0.2 < 1 - len(kept) / len(lossy) < 0.8
        assert kept == {k: ideal[k] for k in kept}
    # Bernoulli: the k-th pose is lost iff its own uniform is below p, so the poses lost at 0.3
    # are among those lost at 0.6.
    lost = {p: {k for k, v in link_trace(p).items() if v is None} for p in (0.3, 0.6)}
    assert lost[0.3] < lost[0.6]


def test_an_ideal_link_makes_no_generator(monkeypatch):
    # Lossless with a constant delay: nothing to draw, so no stream is ever made (a swarm of
    # 1000 robots would otherwise seed a million generators).
    def refuse(*a, **k):
        raise AssertionError("a generator was made")

    monkeypatch.setattr(np.random, "default_rng", refuse)
    for cfg in (net(), net(latency_ms=30), net(loss=0.0, loss_model="gilbert_elliott")):
        rx = Receiver(0, 3, seed=0, net=cfg)
        for seq in range(5):
            assert rx.offer(1 + seq % 2, seq, 0.1 * seq, O, O, now=0.1 * seq) == "queued"
        assert len(rx.release(1.0)) == 5


def run_trace(seed: int, senders_order: list[int]) -> dict[int, list]:
    """Per-link (decision, release time) trace of 200 messages per sender."""
    rx = Receiver(0, 4, seed=seed, net=net(loss=0.3, loss_model="gilbert_elliott",
                                           latency_ms=20, jitter_ms=10))
    trace: dict[int, list] = {j: [] for j in senders_order}
    for seq in range(200):
        t = seq * 0.1
        for j in senders_order:
            decision = rx.offer(j, seq, t, (0.5, 0.5), O, now=t)
            trace[j].append([decision, None])
        for m in rx.release(t + 0.09):
            trace[m.sender][m.seq][1] = m.release_time
    return trace


def test_same_seed_same_trace_whatever_the_interleaving():
    a = run_trace(7, [1, 2, 3])
    assert a == run_trace(7, [1, 2, 3])
    assert a == run_trace(7, [3, 1, 2])  # per-link streams: sender order does not matter
    b = run_trace(8, [1, 2, 3])
    assert a != b
    assert all(a[j] != b[j] for j in (1, 2, 3))
    assert a[1] != a[2]  # links are independent streams, not copies


@settings(max_examples=40, deadline=None)
@given(ops=st.lists(st.tuples(st.integers(0, 4), st.floats(0, 1), st.floats(0, 1),
                              st.booleans()), max_size=80),
       seed=st.integers(0, 1000))
def test_counters_add_up(ops, seed):
    rx = Receiver(0, 5, seed=seed, net=net(topology="disk", range=0.5, loss=0.2,
                                           latency_ms=30, jitter_ms=20))
    t = 0.0
    for seq, (sender, x, y, poll) in enumerate(ops):
        t += 0.01
        rx.offer(sender, seq, t, (x, y), (0.5, 0.5), now=t)
        if poll:
            rx.release(t)
        assert balanced(rx.counters())
    rx.release(math.inf)
    c = rx.counters()
    assert balanced(c) and c["queued"] == 0
    assert c["received"] == sum(1 for s, *_ in ops if s != 0)


def test_merge_counters():
    a = Receiver(0, 2, seed=0, net=net(latency_ms=10))
    b = Receiver(1, 2, seed=0, net=net(latency_ms=30))
    a.offer(1, 0, 0.0, O, O, now=0.0)
    b.offer(0, 0, 0.0, O, O, now=0.0)
    a.release(1.0)
    b.release(1.0)
    idle = Receiver(0, 2, seed=0, net=net()).counters()
    m = merge_counters([a.counters(), b.counters(), idle])
    assert m["delivered"] == 2 and m["delay_n"] == 2
    assert m["delay_min"] == m["delay_max"] == 1.0  # the idle receiver's 0.0 is not a minimum
    assert all(math.isnan(v) for v in delay_mean_std(idle))


def test_delay_percentiles_from_the_histogram_match_the_delays_to_half_a_bin():
    from swarm_emulator.netmodel.link import delay_percentile

    rng = np.random.default_rng(7)
    a = Receiver(0, 3, 0, NetworkConfig())
    b = Receiver(0, 3, 0, NetworkConfig())
    delays = np.concatenate([rng.exponential(0.004, 3000), rng.uniform(0.1, 2.0, 50)])
    for k, d in enumerate(delays):  # release every message at now = sent_at + d
        r = a if k % 2 else b
        r.offer(1 + k % 2, k, 100.0, (0.5, 0.5), (0.5, 0.5), 100.0)
        r.release(100.0 + d)
    merged = merge_counters([a.counters(), b.counters()])  # percentiles survive the merge
    for q in (0.5, 0.9, 0.99):
        exact = np.quantile(delays, q, method="inverted_cdf")
        half_bin = 0.05e-3 if exact < 0.1 else 0.5e-3
        assert abs(delay_percentile(merged, q) - exact) <= half_bin + 1e-12
    assert np.isnan(delay_percentile(Receiver(0, 3, 0, NetworkConfig()).counters(), 0.5))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), r=st.floats(0.01, 1.5))
def test_admit_matrix_is_the_per_message_answer(seed, r):
    from swarm_emulator.netmodel.topology import admit_matrix

    rng = np.random.default_rng(seed)
    P = rng.uniform(0, 1, (30, 2))
    P[1] = P[0] + (r, 0.0)  # a pair exactly at the range, and one a hair beyond
    P[3] = P[2] + (0.0, np.nextafter(r, 2.0))
    ids = np.arange(30)
    for top in (Disk(r), Disk(None), Full(), Graph([(0, 1), (5, 2), (29, 3)])):
        A = admit_matrix(top, ids, ids[::-1], P, P[::-1])
        expected = [[top.admits(i, j, P[i], P[j], {}) for j in ids[::-1]] for i in ids]
        assert (A == np.array(expected)).all()
    assert admit_matrix(KNearest(2), ids, ids, P, P) is None


# ---------------------------------------------------------------- relayed batches

NETS = {"ideal": {}, "range": {"topology": "disk", "range": 0.4}, "latency": {"latency_ms": 150},
        "lossy": {"loss": 0.3, "latency_ms": 20, "jitter_ms": 10},
        "knn": {"topology": "knn", "k": 2, "latency_ms": 30}}


def _release_all(rx, t, stamped_deliveries):
    """Every delivery (sender, seq, position) released by ``t``."""
    for d in rx.release(t, (0.5, 0.5)):
        stamped_deliveries.append((d.sender, d.seq, d.position))


@pytest.mark.parametrize("name", NETS)
@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 1000), arrive=st.floats(0.0, 0.004))
def test_a_relayed_batch_is_decided_as_its_poses_one_by_one(name, seed, arrive):
    # Four slots of five robots a period, for a second; robot 0 hears every slot as one batch
    # (offer_batch, its own pose in it) or pose by pose (offer): the same counters and the
    # same deliveries at each tick
    n, rng = 20, np.random.default_rng(seed)
    one, bulk = (Receiver(0, n, seed=seed, net=net(**NETS[name])) for _ in range(2))
    got_one, got_bulk = [], []
    for tick in range(10):
        for slot in range(4):
            sent = tick * 0.1 + slot * 0.025 + rng.uniform(0, 0.001, 5)
            ids = np.arange(slot, n, 4)
            pos = rng.uniform(0, 1, (5, 2))
            at = float(sent.max()) + arrive  # when the relay's message came in
            for j in range(5):
                one.offer(int(ids[j]), tick, float(sent[j]), tuple(pos[j]), (0.5, 0.5), now=at)
            bulk.offer_batch(ids, np.full(5, tick), sent, pos, (0.5, 0.5), at)
        t = (tick + 1) * 0.1
        _release_all(one, t, got_one)
        _release_all(bulk, t, got_bulk)
        assert sorted(got_one) == sorted(got_bulk)
        a, b = one.counters(), bulk.counters()
        assert {k: v for k, v in a.items() if not k.startswith("delay_s")} == \
               {k: v for k, v in b.items() if not k.startswith("delay_s")}
        assert a["delay_sum"] == pytest.approx(b["delay_sum"], abs=1e-9)
        assert a["delay_sumsq"] == pytest.approx(b["delay_sumsq"], abs=1e-9)
    assert got_one and balanced(one.counters())


def test_a_robot_measures_what_its_relay_decided_from_availability_and_a_late_message_s_lateness():
    # a message on time for its tick (at 10.1) counts each pose from its availability; one
    # that came after its tick reached the control loop when it was taken in, so its poses
    # count from their availability plus the time from the tick to then (not to its arrival:
    # a pose the relay held for the tick waited for the robot's sampling)
    rx = Receiver(0, 3, seed=0, net=net(latency_ms=50))
    # received, lost, out of range, reordered, queued and delivered at the relay
    rx.take_decided(np.array([10.0, 10.01]), np.array([10.05, 10.06]), 10.09, 10.1, (5, 1, 1, 0, 1, 2),
                    taken=10.1)
    c = rx.counters()
    assert (c["delay_min"], c["delay_max"]) == (pytest.approx(0.05), pytest.approx(0.05))
    assert (c["received"], c["dropped_loss"], c["dropped_range"], c["queued"], c["delivered"]) == (5, 1, 1, 1, 2)
    assert c["undelivered"] == 0 and balanced(c)
    rx.take_decided(np.array([10.02]), np.array([10.07]), 10.13, 10.1, (7, 1, 1, 0, 1, 4), taken=10.13)
    c = rx.counters()
    assert c["delay_max"] == pytest.approx(0.05 + 0.03)  # taken as it came, 30 ms after its tick
    # the relay delivered four, the robot took three in: one was lost on the way
    assert c["undelivered"] == 1 and c["received"] == c["delivered"] + c["undelivered"] + 1 + 1 + 1
    rx.take_decided(np.array([10.03]), np.array([10.06]), 10.14, 10.1, (8, 1, 1, 0, 1, 5), taken=10.2)
    assert rx.counters()["delay_max"] == pytest.approx(0.03 + 0.1)  # the robot ticked without it
    assert "undelivered" not in Receiver(0, 3, seed=0, net=net()).counters()  # a robot of its own


def test_a_batch_skips_the_receivers_own_pose_and_refuses_foreign_ids():
    rx = Receiver(1, 3, seed=0, net=net())
    rx.offer_batch(np.array([0, 1, 2]), np.zeros(3, int), np.zeros(3), np.full((3, 2), 0.5), O, 0.0)
    assert rx.counters()["received"] == 2
    with pytest.raises(ValueError, match="outside"):
        rx.offer_batch(np.array([3]), np.zeros(1, int), np.zeros(1), np.full((1, 2), 0.5), O, 0.0)


def test_only_a_deterministic_receiver_takes_poses_handed_over():
    # a driver may hold poses only where every one is released at its send time + one delay
    with pytest.raises(ValueError, match="deterministic"):
        Receiver(0, 3, seed=0, net=net(loss=0.3)).handed_over(1, 0)
    rx = Receiver(0, 3, seed=0, net=net(latency_ms=20))
    rx.handed_over(2, 1)
    assert (rx.counters()["received"], rx.counters()["queued"], rx.counters()["dropped_range"]) == (3, 2, 1)
    rx.released_handed(2, 0.025)
    c = rx.counters()
    assert (c["queued"], c["delivered"], c["delay_n"]) == (0, 2, 2) and balanced(c)
    assert c["delay_min"] == c["delay_max"] == 0.025


@settings(max_examples=100, deadline=None)
@given(delays=st.lists(st.one_of(st.floats(-0.01, 0.2), st.floats(0.0, 70.0)), max_size=40))
def test_a_batch_of_delays_is_counted_as_each_delay_alone(delays):
    # a relayed robot's few delays are counted in Python scalars, a large batch in numpy
    # (wire.FEW): both as one _count_delay call per delay
    batch, alone = Receiver(0, 3, 0, NetworkConfig()), Receiver(0, 3, 0, NetworkConfig())
    batch._count_delays(np.array(delays, dtype=float))
    for d in delays:
        alone._count_delay(d)
    assert batch.counters() == alone.counters()


def test_the_squares_of_a_batch_of_long_delays_do_not_wrap():
    # each square fits in int64 (2.9 s is 2.9e9 ns), twenty of them do not
    batch, alone = Receiver(0, 3, 0, NetworkConfig()), Receiver(0, 3, 0, NetworkConfig())
    batch._count_delays(np.full(20, 2.9))
    for _ in range(20):
        alone._count_delay(2.9)
    assert batch.counters() == alone.counters()
    assert batch.counters()["delay_sumsq"] == pytest.approx(20 * 2.9 ** 2)


counter_values = st.one_of(st.integers(0, 10**12), st.floats(0, 1e6))
# a receiver's counters: its delays' count, sums and extremes together, and any others
robot_counters = st.builds(
    lambda n, lo, hi, rest: {"delay_n": n, "delay_min": lo, "delay_max": hi, **rest},
    st.integers(0, 9), st.floats(0, 1), st.floats(0, 1),
    st.dictionaries(st.sampled_from(["sent", "delay_sum", "dh3", "dh70", "undelivered"]), counter_values))


@settings(max_examples=200, deadline=None)
@given(updates=st.lists(st.tuples(st.integers(0, 5), st.one_of(robot_counters, st.dictionaries(
    st.sampled_from(["refused_pose_malformed", "sent"]), counter_values))), max_size=30))
def test_counters_kept_merged_are_merge_counters_of_the_latest_to_the_bit(updates):
    from swarm_emulator.netmodel.link import Merged

    merged, latest = Merged(), {}
    for part, counters in updates:
        merged[part] = latest[part] = counters
        assert merged.totals() == merge_counters(latest.values())


def test_counters_with_delays_but_not_their_extremes_are_merged_without_them():
    # what no robot sends, but one with stolen credentials may: the run goes on
    from swarm_emulator.netmodel.link import Merged

    odd, robot = {"delay_n": 3, "sent": 1}, {"delay_n": 1, "delay_min": 0.002, "delay_max": 0.003, "sent": 2}
    merged = Merged()
    merged[0], merged[1] = odd, robot
    for totals in (merged.totals(), merge_counters([odd, robot])):
        assert totals == {"delay_n": 4, "sent": 3, "delay_min": 0.002, "delay_max": 0.003}
        assert delay_mean_std(totals) == (0.0, 0.0)


@settings(max_examples=200, deadline=None)
@given(updates=st.lists(st.tuples(st.integers(0, 5), st.booleans(), st.one_of(robot_counters, st.dictionaries(
    st.sampled_from(["refused_pose_malformed", "sent", "dh3"]), counter_values))), max_size=30))
def test_counters_updated_by_those_that_changed_are_merge_counters_of_the_latest_to_the_bit(updates):
    # a robot's counters, all of them or those that changed (agent.robot), kept merged
    from swarm_emulator.netmodel.link import Merged

    merged, latest = Merged(), {}
    for part, full, counters in updates:
        if full:
            merged[part] = dict(counters)
            latest[part] = counters
        else:  # a part not held yet waits for its counters whole
            merged.update(part, dict(counters))
            if part in latest:
                latest[part] = {**latest[part], **counters}
        assert merged.totals() == merge_counters(latest.values())
        assert merged.parts == latest
