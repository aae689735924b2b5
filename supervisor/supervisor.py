"""The supervisor process: ``swarm supervisor --run RUN --connect EP --config FILE --out DIR``.

It sees ground truth (each robot's true state on ``truth/<id>``, which bypasses the network
model) and liveliness, and

* waits until every robot is up, then starts them all at one instant t0 (its "start" command,
  repeated every ``HEARTBEAT_S`` by a thread of its own, is also the heartbeat the robots' and
  relays' watchdogs listen for: a slow sample must not silence it);
* samples H_alpha of the alive robots at ``run.metrics_hz`` with the same code as the robots;
* injects the config's failures at their times and records when each was detected: crash
  (the robot SIGKILLs itself on command, so this works across hosts) and stop are detected by the
  liveliness DELETE, freeze and silent by the robot's telemetry (its reported mode);
* tells a robot that died unasked (its token gone, or its telemetry silent for
  ``network.staleness_s``: a SIGSTOPped robot keeps its token until its zenoh lease runs out)
  from one that comes back (``robot_lost``, then ``robot_rejoined``, in events.jsonl);
* rides out a router outage: when zenoh drops every token because this session lost its
  router (the session lists no router at once or within ``VANISH_GRACE_S``), or every robot falls silent at once with its
  token still up (a router that stopped routing: hung, or shutting down), nobody is lost; it
  stops sampling (a gap in metrics.csv), injecting and judging, waits up to ``run.watchdog_s``
  (as long as the robots' watchdogs wait for its heartbeat) for the router and every robot to
  be back (clients reconnect by themselves and re-declare their tokens), records
  ``outage_start``, ``router_back`` and ``outage_end``, and carries on; a robot that is not back
  by then is lost; if none is, the run fails with one line naming the router;
* decides convergence with the rule ``swarm sim`` uses (``supervisor.convergence``: every robot
  within ``run.tolerance`` of the point its law drives it to, by its own report), stops the
  robots and writes the run directory (metrics.csv, trajectories.csv, events.jsonl,
  recording.rrd, summary.json).
"""

from __future__ import annotations

import math
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zenoh

from swarm_emulator.agent import control, dynamics, laws
from swarm_emulator.agent.density import Grid, density_from_config
from swarm_emulator.netmodel import session, wire
from swarm_emulator.netmodel.link import Merged, merge_counters
from swarm_emulator.supervisor import fidelity
from swarm_emulator.supervisor.convergence import Convergence
from swarm_emulator.supervisor.records import (EventLog, FailureBook, Recording, RunRecords,
                                               message_fields, run_summary, write_json)
from swarm_emulator.supervisor.sampling import Sampler
from swarm_emulator.supervisor.settings import REPORTED_FAILURES, SupervisedScenario

EXIT_FAILED = 1
# Its line once it listens and has opened its records, before it waits for the robots.
UP_LINE = "supervisor: up"
# How long a vanished token waits for the session to say whether its router went too: zenoh
# drops the tokens and the router's transport on one event, but in either order (a supervisor
# once drained all three DELETEs of a killed router while its session still listed it)
VANISH_GRACE_S = 0.1
# Every robot hears the heartbeat: 100 robots at 10 a second were 1000 deliveries a second for
# a watchdog of seconds. Twice a second is ten beats to the default run.watchdog_s.
HEARTBEAT_S = 0.5


class RunFailed(RuntimeError):
    """The run could not go on; the message says why in one line."""


@dataclass
class Outage:
    """Nothing comes through the router: this session lost it (every token went at once), or
    every robot fell silent at once. No robot is to blame."""
    t_start: float
    since: float  # Unix time: a robot is back when it holds a token and was heard after this
    robots: frozenset[int]  # up when it began: the ones to wait for
    router_gone: bool  # the session lists no router (until it is back)


def main(cfg: SupervisedScenario, run: str, connect: list[str], run_dir: Path,
         launched_at: float | None = None, auth=None, law=None, view: str | None = None) -> int:
    """Supervise run ``run``; ``launched_at`` (Unix time) is when the whole run was launched,
    for the start-up time in the summary (default: when this process started); ``auth``: its
    credentials for a secured router (``netmodel.security``); ``law``: the scenario's law,
    built by the caller (None: built here), whose cost is logged; ``view``: a live viewer's
    gRPC URL (``supervisor.view``), streamed the recording as it is made."""
    launched_at = time.time() if launched_at is None else launched_at
    stopping = session.stop_on_signals()
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    control.tune_allocator()
    z = session.open_client(connect, cfg.run.connect_timeout_s, "supervisor", auth)
    if z is None:
        return EXIT_FAILED
    try:
        with z:
            return Supervisor(cfg, run, z, run_dir, stopping, launched_at, ", ".join(connect),
                              law, view).run()
    except RunFailed as exc:
        print(f"supervisor: {exc}", file=sys.stderr)
        return EXIT_FAILED


class Supervisor:
    def __init__(self, cfg: SupervisedScenario, run: str, z: zenoh.Session, run_dir: Path,
                 stopping: threading.Event, launched_at: float, router: str = "its router",
                 law=None, view: str | None = None):
        self.cfg, self.z, self.run_dir, self.stopping = cfg, z, run_dir, stopping
        self.view = view
        self.launched_at, self.router = launched_at, router
        self.n = cfg.swarm.n_robots
        self.keys = session.Keys(run)
        law = laws.make_law(cfg) if law is None else law  # built here unless the caller did
        self.cost = laws.scenario_cost(law, cfg)  # what H_alpha logs
        self.reports = laws.report_names(law)  # its figures, columns of the records
        self.grid = Grid(cfg.environment.resolution, density_from_config(cfg.environment))
        self.alive: set[int] = set()
        self.truth: dict[int, wire.Truth] = {}
        self.counters = Merged()  # last counters of every robot, dead ones included
        self.lost: set[int] = set()  # robots that went (token or telemetry) without an injected failure
        self.down: dict[int, float] = {}  # lost and not back yet -> when it went (Unix time)
        self.rejoined: list[int] = []
        self.heard: dict[int, float] = {}  # robot -> when its latest telemetry came in
        self.outage: Outage | None = None
        self.vanished: dict[int, float] = {}  # token gone, cause not yet known -> when
        self.stopping_robots = False  # our stop command went out: tokens going now are obeying it
        self.refused_truth: dict[str, int] = {}  # refused_truth_<reason> -> count
        self.relays: dict[str, dict[str, int]] = {}  # a relay's key -> its latest report
        self.law_errors: set[tuple[int, str]] = set()  # (robot, kind) reported in events.jsonl
        self.window = fidelity.Window()  # the delivered figures of the last seconds
        self.heartbeat_slip = 0.0  # the longest gap between heartbeats beyond their period
        self.last_truth = time.time()
        self.t0: float | None = None

    # ---- the run --------------------------------------------------------------------------

    def run(self) -> int:
        keys, z = self.keys, self.z
        self.live_sub = z.liveliness().declare_subscriber(
            keys.robot_alive_all, zenoh.handlers.RingChannel(4 * self.n + 64), history=True)
        self.truth_room = 16 * self.n + 64
        self.truth_sub = z.declare_subscriber(keys.truth_all, zenoh.handlers.RingChannel(self.truth_room))
        self.cmd_pub = z.declare_publisher(keys.cmd_all, **session.COMMAND_QOS)
        self.relay_sub = z.declare_subscriber(keys.relay_report_all, zenoh.handlers.RingChannel(64))
        token = z.liveliness().declare_token(keys.supervisor_alive)  # last: alive means listening
        self.events = EventLog(self.run_dir / "events.jsonl")
        self.book = FailureBook(self.events)
        try:
            # Opened before the robots start (rerun's import and the file: ~0.4 s of CPU), not
            # once they are all up: by then a hundred robots tick and it took 3 s of wall time
            # (measured with the fork server: `git show d1aafe5:docs/benchmarks.md`). The runner
            # starts forked robots on the line after it.
            records = RunRecords(self.run_dir, self.reports, self.cfg.swarm.dynamics == "unicycle",
                                 view=self.view)
            print(f"{UP_LINE}, waiting for {self.n} robots", file=sys.stderr, flush=True)
            try:
                self._wait_for_robots()
            except BaseException:
                records.close()
                raise
            return self._supervise(records)
        finally:
            self._stop_robots()
            self.events.close()
            for entity in (token, self.cmd_pub, self.truth_sub, self.live_sub, self.relay_sub):
                entity.undeclare()

    def _stop_robots(self, timeout: float = 3.0) -> None:
        """Tell every robot to stop, again every 0.2 s until their tokens are gone (or the
        timeout: a robot that missed it all exits by its watchdog)."""
        self.stopping_robots = True
        deadline = time.time() + timeout
        while True:
            self.cmd_pub.put(wire.encode_command("stop", time.time()))
            self._wait_until(min(deadline, time.time() + 0.2), stop_early=False)
            if not self.alive or time.time() >= deadline:
                return

    def _wait_for_robots(self) -> None:
        deadline = time.time() + self.cfg.run.startup_timeout_s
        while not (len(self.alive) == self.n and len(self.truth) == self.n):
            if self.stopping.is_set():
                raise RunFailed("interrupted while waiting for the robots")
            if time.time() > deadline:
                missing = sorted(set(range(self.n)) - (self.alive & set(self.truth)))
                raise RunFailed(f"robots {missing} did not come up within "
                                f"run.startup_timeout_s = {self.cfg.run.startup_timeout_s:g} s")
            self._wait_until(time.time() + 0.02)

    def _supervise(self, records: RunRecords) -> int:
        """Tick at ``run.metrics_hz`` from t0 until converged, out of time, out of robots or
        stopped, into ``records`` (closed here); then write the summary (also when the run
        failed, with the reason)."""
        self.sampler = Sampler(self.cost, self.grid, records, self.cfg.swarm.radius,
                               lambda t, i, j, depth, at: self.events.write("collision", t, robots=[i, j],
                                                                            depth=depth, at=at),
                               dynamics.look_ahead(self.cfg))
        self.t0 = time.time()
        self.events.write("run_start", 0.0, t0_unix=self.t0, robots=self.n,
                          startup_s=round(self.t0 - self.launched_at, 3))
        self.pending = sorted(self.cfg.failures, key=lambda f: f.at_s)
        self.conv = self._new_convergence()
        period = 1.0 / self.cfg.run.metrics_hz
        converged, failed, tick = False, None, 0
        beating = threading.Event()
        # at most HEARTBEAT_S apart and six to a watchdog, never more often than samples
        beat_every = max(period, min(HEARTBEAT_S, self.cfg.run.watchdog_s / 6))
        beat = threading.Thread(target=self._beat, args=(beat_every, beating), daemon=True)
        try:
            while True:
                now = time.time()
                t = now - self.t0
                self._drain(now)
                self._check_robots(now)
                if not self._ride_out(now):  # while the router is gone: no samples, no verdicts
                    self._inject_due(t, records.recording)
                    self._check_telemetry(now)
                    residuals = self._sample(t)
                    if self.conv.update(t, residuals) and not self.pending and not self.book.awaiting:
                        converged = True
                        break
                if beat.ident is None:  # after the first sample: H_initial is the start's
                    self._start()
                    beat.start()
                if self._should_end(t):
                    break
                # the next tick on the schedule; one that is already past is skipped, not
                # caught up with a burst of samples at one instant
                tick = max(tick + 1, math.floor((time.time() - self.t0) / period) + 1)
                self._wait_until(self.t0 + tick * period)
        except RunFailed as exc:
            failed = str(exc)  # still write what was measured, and say why it ended
        finally:
            beating.set()
            if beat.ident is not None:
                beat.join()
            records.close()
        self._write_summary(converged, failed, records.view_summary())
        if failed:
            raise RunFailed(failed)
        return 0

    def _beat(self, period: float, done: threading.Event) -> None:
        """The start command every ``period`` until ``done``: the robots' heartbeat. In a
        thread, because one sample of 30 robots' H_alpha took 0.2-0.8 s on a busy 2-core
        machine and a soak run's loop once stalled 6 s, past every robot's watchdog."""
        last = time.monotonic()
        while not done.wait(max(0.0, last + period - time.monotonic())):
            now = time.monotonic()
            self.heartbeat_slip = max(self.heartbeat_slip, now - last - period)
            last = now
            self._start()

    def _start(self) -> None:
        self.cmd_pub.put(wire.encode_command("start", time.time(), t0=self.t0))

    def _new_convergence(self) -> Convergence:
        return Convergence(self.cfg.run.tolerance, self.cfg.run.settle_s)

    def _inject_due(self, t: float, rec: Recording) -> None:
        """Inject every failure whose time has come; convergence is then judged afresh."""
        while self.pending and self.pending[0].at_s <= t:
            self._inject(self.pending.pop(0), t, rec)
            self.conv = self._new_convergence()

    def _check_telemetry(self, now: float) -> None:
        if now - self.last_truth > self.cfg.run.watchdog_s and self.alive:
            raise RunFailed(f"no telemetry from any robot for {now - self.last_truth:.1f} s "
                            "(is the router still up?)")

    def _up(self) -> set[int]:
        """The robots holding a token and not lost for silence."""
        return self.alive - self.down.keys()

    def _check_robots(self, now: float) -> None:
        """A robot with a token but no telemetry for ``network.staleness_s`` and a control period
        (stopped, say) is lost, as its neighbours forget it then; one lost that holds a token
        and talks again has rejoined (its neighbours re-admit it at its next pose)."""
        if self.stopping_robots or self.outage is not None:
            return
        stale, t = self.cfg.network.staleness_s, self._t(now)
        period = 1.0 / self.cfg.control.rate_hz
        up = self._up() - self.book.awaiting.keys()
        silent = {i for i in up if now - self.heard.get(i, self.t0) > stale}
        if len(silent) > 1 and 2 * len(silent) > len(up):
            # Most of them at once: not them but the router (stopped routing) or the machine
            # (a soak on a loaded 2-core machine saw 29 of 30 robots silent 1.3 s together).
            # Wait for all of them; the outage began at the last word heard from the silent.
            self._outage_begins(now, up, router_gone=False,
                                silent_since=round(self._t(max(self.heard.get(i, self.t0) for i in silent)), 6))
            return
        for i in sorted(self.alive):
            quiet = now - self.heard.get(i, self.t0)
            if i in self.down:
                if quiet < stale and self.heard.get(i, -math.inf) > self.down[i]:
                    del self.down[i]
                    self.rejoined.append(i)
                    self.events.write("robot_rejoined", t, robot=i)
            elif quiet > stale + period and i not in self.book.awaiting:
                # a period more than the outage test above: robots tick in phase slots, so when
                # the router stops, the first slot's robots go stale up to a period before the
                # last's, and a robot of three was lost just before the outage was seen
                self._lose(i, now, "telemetry", silent_s=round(quiet, 6))

    def _lose(self, i: int, now: float, by: str, **fields) -> None:
        self.lost.add(i)
        self.down[i] = now
        self.events.write("robot_lost", self._t(now), robot=i, by=by, **fields)

    def _outage_begins(self, now: float, robots: set[int], router_gone: bool, **fields) -> None:
        self.outage = Outage(self._t(now), now, frozenset(robots), router_gone)
        self.events.write("outage_start", self.outage.t_start, robots=sorted(robots),
                          by="tokens" if router_gone else "silence", **fields)

    def _back(self, o: Outage) -> set[int]:
        return {i for i in o.robots if i in self.alive and self.heard.get(i, -math.inf) > o.since}

    def _ride_out(self, now: float) -> bool:
        """During a router outage: note the router's return, end the outage once every robot
        is back, give up after ``run.watchdog_s`` (the robots' watchdogs end them then, as
        nobody reaches them). Whether the outage goes on."""
        o = self.outage
        if o is None:
            return False
        t = self._t(now)
        if o.router_gone and self.z.info.routers_zid():
            o.router_gone = False
            self.events.write("router_back", t, down_s=round(t - o.t_start, 6))
        back = self._back(o)
        if not o.router_gone and back == o.robots:
            self._outage_over(now, back)
            return False
        if t - o.t_start <= self.cfg.run.watchdog_s:
            return True
        limit = f"run.watchdog_s = {self.cfg.run.watchdog_s:g} s"
        if o.router_gone:
            raise RunFailed(f"lost the router at {self.router} and it was not back within {limit}")
        if not back:
            raise RunFailed(f"heard no robot through the router at {self.router} for {limit}")
        self._outage_over(now, back)
        for i in sorted(o.robots - back):  # the router came back, these robots did not
            if not self.book.detected(i, t, "liveliness", ("crash", "stop")):
                self._lose(i, now, "outage")
        return False

    def _outage_over(self, now: float, back: set[int]) -> None:
        o, t = self.outage, self._t(now)
        back = sorted(back)
        self.events.write("outage_end", t, robots=back, missing=sorted(o.robots - set(back)),
                          outage_s=round(t - o.t_start, 6))
        self.outage = None
        # their telemetry is on its way again: silence is counted from now, and convergence
        # is judged afresh
        for i in back:
            self.heard[i] = max(self.heard.get(i, now), now)
        self.last_truth = now
        self.conv = self._new_convergence()
        self.window = fidelity.Window()  # not across the gap: the outage was no overload

    def _sample(self, t: float) -> dict[int, float]:
        """Record the up robots' true state; returns the residuals convergence is judged on
        (a frozen robot cannot move: it is left out)."""
        pos = {i: np.array(self.truth[i].p) for i in sorted(self._up()) if i in self.truth}
        residuals = {i: self.truth[i].residual for i in pos if self.truth[i].mode != "frozen"}
        totals = self.counters.totals()
        self.sampler.sample(t, pos, residuals, {i: list(self.truth[i].neighbors) for i in pos},
                            totals, stamps={i: self.truth[i].t - self.t0 for i in pos},
                            reports={i: self.truth[i].report for i in pos} if self.reports else None,
                            headings={i: self.truth[i].heading for i in pos} if self.sampler.look_ahead else None)
        change = self.window.update(t, totals, self.cfg.network, self.cfg.control.rate_hz)
        if change is not None:
            kind, why = change
            self.events.write(kind, t, reasons=why)
        return residuals

    def _should_end(self, t: float) -> bool:
        """Out of time, out of robots or stopped; losing every robot unasked is a failure
        (during a router outage nobody is lost)."""
        up = self._up()
        settled = self.outage is None and not self.vanished
        if settled and not up and self.lost:
            raise RunFailed(f"lost all robots, {len(self.lost)} of them without an injected failure")
        return t >= self.cfg.run.duration_s or (settled and not up) or self.stopping.is_set()

    def _write_summary(self, converged: bool, failed: str | None, view: dict) -> None:
        t_end = time.time() - self.t0
        self.events.write("run_end", t_end, converged=converged,
                          interrupted=self.stopping.is_set(), failed=failed)
        # the relays' refusals (netmodel.relay) are poses no robot saw: count them too
        totals = merge_counters([*self.counters.parts.values(), self.refused_truth, *self.relays.values()])
        summary = run_summary(
            "emulator", self.cfg, self.sampler.H_initial, self.sampler.H,
            self.conv.t_converged if converged else None, t_end,
            {i: self.truth[i].p for i in self._up() if i in self.truth},
            **message_fields(totals),
            malformed_truth=sum(self.refused_truth.values()),
            **self.book.summary(),
            lost=sorted(self.lost),
            rejoined=self.rejoined,
            law_final=dict(self.sampler.records.final),
            **self.sampler.contacts.summary(),
            interrupted=self.stopping.is_set(),
            failed=failed,
            convergence_note=self.sampler.convergence_note(converged),
            fidelity=self._fidelity(totals, t_end, converged or failed is not None),
            startup_s=self.t0 - self.launched_at,
            **view)
        write_json(self.run_dir / "summary.json", summary)

    def _fidelity(self, totals: dict, t_end: float, ended_early: bool) -> dict:
        fig = fidelity.figures(totals, self.cfg.network, self.cfg.control.rate_hz)
        fig["heartbeat_slip_s"] = round(self.heartbeat_slip, 3)
        if not ended_early and not self.stopping.is_set():
            fig["end_overshoot_s"] = round(t_end - self.cfg.run.duration_s, 3)
        return fidelity.verdict(fig)

    # ---- inputs ---------------------------------------------------------------------------

    def _t(self, now: float) -> float:
        return 0.0 if self.t0 is None else now - self.t0

    def _drain(self, now: float) -> None:
        while (s := self.live_sub.try_recv()) is not None:
            i = session.key_id(s.key_expr)
            if i is None or i >= self.n:
                continue
            if s.kind == zenoh.SampleKind.PUT:
                self.alive.add(i)
            else:
                self.alive.discard(i)
                if self.outage is None and self.t0 is not None and not self.stopping_robots:
                    self.vanished[i] = now  # a death, or the router's: _settle decides
                elif self.outage is None:
                    self._detected(i, now, "liveliness", expected=("crash", "stop"))
        self._settle(now)
        while (s := self.relay_sub.try_recv()) is not None:
            report = wire.parse_relay_report(s.payload.to_bytes())
            if isinstance(report, wire.Refusal):
                self._refuse_truth(report)  # a relay's telemetry
            else:
                self.relays[str(s.key_expr)] = report
        # At most a ring's worth per call: 30 robots send 300 a second, and on a loaded machine
        # a soak's supervisor decoded them no faster than they came, so an unbounded drain never
        # returned (3 minutes without a sample); the ring keeps the newest, which is what counts.
        budget = self.truth_room
        while budget and (s := self.truth_sub.try_recv()) is not None:
            budget -= 1
            m = wire.parse_truth(s.payload.to_bytes(), self.n, key_id=session.key_id(s.key_expr))
            if not isinstance(m, wire.Refusal) and abs(now - m.t) > wire.MAX_CLOCK_GAP_S:
                m = wire.Refusal.CLOCK_GAP  # as a robot refuses such poses
            if isinstance(m, wire.Refusal):
                self._refuse_truth(m)
                continue
            old = self.truth.get(m.id)
            if old is None or m.seq > old.seq:
                self.truth[m.id] = m
                if m.counters:  # robots send their counters only now and then (agent.robot)
                    if m.counters_full:
                        self.counters[m.id] = m.counters
                    else:  # those that changed since its previous counters
                        self.counters.update(m.id, m.counters)
                    self._law_errors(m.id, m.counters, now)
                self.last_truth = self.heard[m.id] = now
            if m.mode in REPORTED_FAILURES:
                self._detected(m.id, now, "telemetry", expected=(REPORTED_FAILURES[m.mode],))

    def _law_errors(self, i: int, counters: dict, now: float) -> None:
        """A ``law_error`` event at the first count of each kind of a robot's law errors (a
        robot sends its counters at once when a kind first occurs; its log has the traceback)."""
        for kind in laws.ERROR_KINDS:
            if counters.get(laws.error_key(kind), 0) > 0 and (i, kind) not in self.law_errors:
                self.law_errors.add((i, kind))
                self.events.write("law_error", self._t(now), robot=i, kind=kind)

    def _refuse_truth(self, reason: wire.Refusal) -> None:
        key = wire.refusal_key("truth", reason)
        self.refused_truth[key] = self.refused_truth.get(key, 0) + 1

    def _settle(self, now: float) -> None:
        """Tokens that vanished: all of them the router's if this session lists no router
        within VANISH_GRACE_S (zenoh drops every token when the session loses its router;
        measured in docs/reliability.md), otherwise each a robot's death, timed when its
        DELETE came in."""
        if not self.vanished:
            return
        if self.outage is None and not self.z.info.routers_zid():
            self._outage_begins(min(self.vanished.values()),
                                (self.alive | self.vanished.keys()) - self.down.keys(), router_gone=True)
        if self.outage is not None:
            self.vanished.clear()
            return
        for i, at in sorted(self.vanished.items()):
            if now - at >= VANISH_GRACE_S:
                del self.vanished[i]
                self._detected(i, at, "liveliness", expected=("crash", "stop"))

    def _wait_until(self, deadline: float, stop_early: bool = True) -> None:
        """Sleep to the next tick, draining every 5 ms so detections are timed to 5 ms, not
        to the metrics period."""
        while (now := time.time()) < deadline and not (stop_early and self.stopping.is_set()):
            self._drain(now)
            time.sleep(min(0.005, max(0.0, deadline - now)))

    def _inject(self, failure, t: float, rec: Recording) -> None:
        for r in failure.robots:
            if self.book.inject(r, failure.mode, t, r in self.alive, rec):
                self.z.put(self.keys.cmd(r), wire.encode_command(failure.mode, time.time()),
                           **session.COMMAND_QOS)

    def _detected(self, i: int, now: float, by: str, expected: tuple[str, ...]) -> None:
        t = self._t(now)
        if self.book.detected(i, t, by, expected):
            return
        if by == "liveliness" and self.t0 is not None and not self.stopping_robots \
                and not self.stopping.is_set() and i not in self.down:
            # not a failure we injected (whoever stops us, the runner, stops them too)
            self._lose(i, now, by)
