"""What one robot decides, with no clock and no middleware of its own.

:class:`RobotLogic` holds a robot's state (its position, its mode, the neighbour table built from
what its network model released, its counters) and turns inputs into decisions: a command to
obey, a pose heard, the deliveries due by a time, a control tick. Every method takes the time
as an argument. Two drivers call it and nothing else decides for a robot:

* ``agent.robot`` - a robot as its own OS process over zenoh, on the wall clock;
* ``experiments.run.sim`` - every robot in one process, on a simulated clock.

A behaviour found in one backend is therefore the other's too; what differs is only how poses
travel (zenoh and a router, or a direct hand-over) and what time it is.
"""

from __future__ import annotations

import math
import sys
import traceback
from collections.abc import Callable
from typing import Any

import numpy as np

from swarm_emulator.agent import control, dynamics, laws, safety
from swarm_emulator.agent.density import Grid, Quadrature, density_from_config
from swarm_emulator.agent.settings import RobotScenario
from swarm_emulator.netmodel import wire
from swarm_emulator.netmodel.link import Receiver

MAX_CLOCK_GAP_S = wire.MAX_CLOCK_GAP_S  # a pose sent further from our clock than this is refused
# (robot id, the neighbours its step would use: a mask by id over its table) -> that view's
# control, if the driver has it (a driver that shares the robots' tables, NeighbourTables)
ViewControl = Callable[[int, np.ndarray], control.Control | None]


def _to_stderr(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


class RobotLogic:
    def __init__(self, cfg: RobotScenario, robot_id: int, now: float, grid: Grid | None = None,
                 log: Callable[[str], None] = _to_stderr, tables: NeighbourTables | None = None,
                 law=None):
        """Robot ``robot_id`` of the scenario, created at time ``now``; ``grid`` may be shared
        by robots of one process (it depends on the scenario only); ``log`` takes what the
        robot has to say (its law's first traceback of each kind of error); ``tables``: the
        swarm's, of which this robot's neighbour table is row ``robot_id`` (robots in one
        process, :func:`take_handed_over`), else it has one of its own; ``law``: its law,
        built by the caller (None: built here)."""
        n = cfg.swarm.n_robots
        if not 0 <= robot_id < n:
            raise ValueError(f"robot id {robot_id} outside [0, {n})")
        self.cfg, self.id, self.n, self.log = cfg, robot_id, n, log
        self.law = laws.make_law(cfg) if law is None else law  # one per robot, as the protocol says
        self.max_speed = cfg.control.max_speed
        self._knn = cfg.network.k if cfg.network.topology == "knn" else None  # see _known
        self.grid = grid or Grid(cfg.environment.resolution, density_from_config(cfg.environment))
        self.receiver = Receiver(robot_id, n, cfg.swarm.seed, cfg.network)
        # delays are measured from the start on (obey): before it the robots stand still while
        # the others start, and what the network did then cannot touch the run
        self.receiver.measured = False
        self.pos = control.initial_positions(n, cfg.swarm.seed, cfg.swarm.initial, cfg.swarm.radius,
                                             dynamics.look_ahead(cfg))[robot_id].copy()
        # a unicycle's heading (agent.dynamics), NaN for a point; a law that commands
        # (v, omega) itself (laws.commands) rather than a velocity
        self.unicycle = cfg.swarm.dynamics == "unicycle"
        self.heading = float(dynamics.initial_headings(n, cfg.swarm.seed)[robot_id]) if self.unicycle else math.nan
        self.drives = laws.commands(self.law) == "unicycle"
        self.look_ahead, self.max_turn_rate = cfg.control.look_ahead, cfg.control.max_turn_rate
        self.u = np.zeros(2)
        self.residual = math.nan  # distance to the point the law drives it to, at the last step
        self.mode = "idle"  # until the supervisor's start; then run, frozen, silent or stopped
        # The neighbour table, indexed by robot id (NeighbourTables): newest seq taken in
        # (-1: none), when, when it was sent (the law sees its age), where. Arrays rather than
        # a dict so that a tick's poses go in, and stale ones out, in a few numpy operations
        # however large the swarm.
        if tables is None:
            tables, row = NeighbourTables(n, 1, self.unicycle), 0
        elif tables.seq.shape != (n, n):
            raise ValueError(f"tables of shape {tables.seq.shape} for a swarm of {n} robots")
        else:
            row = robot_id
        self._nb_seq, self._nb_heard, self._nb_sent, self._nb_pos, self._nb_xy, self._nb_msg, self._nb_heading = (
            tables.seq[row], tables.heard[row], tables.sent[row], tables.pos[row], tables.xy[row],
            tables.msg[row], tables.heading[row])
        if self.unicycle and tables.centre is None:
            raise ValueError("tables without the bodies' centres for a swarm of unicycles")
        self._nb_centre = tables.centre[row] if self.unicycle else None
        # the decoded message and the heading of the poses its network model holds that had
        # either, by (sender, seq), until released into the table (a robot's own model only)
        self._queued: dict[tuple[int, int], tuple[Any, float]] = {}
        self.talks = callable(getattr(self.law, "message", None))
        self.message_bytes = cfg.network.max_message_bytes
        self.outgoing: bytes | None = None  # the message the next pose carries
        self.reports = laws.report_names(self.law)
        self.report: dict[str, float] = {}  # the law's figures at its latest tick
        # what it measures of phi: its own noise stream of the run's seed, a draw a tick (a
        # spawn key of two, apart from the initial positions' (0,) and the links' three)
        self.noise = cfg.sensing.noise
        self._sensing = np.random.default_rng(np.random.SeedSequence(cfg.swarm.seed, spawn_key=(robot_id, 1))) \
            if self.noise else None
        self._draw = 0.0
        knows = getattr(self.law, "knows_density", True)
        self._law_grid = self.grid if knows else Quadrature(self.grid)
        self.senses = bool(getattr(self.law, "senses", False)) or not knows  # else no measurement
        # the safety filter after the law (agent.safety): the distance it keeps, or None: none
        self.keep_clear = cfg.safety.kept(cfg.swarm.radius) if cfg.safety.filter == "barrier" else None
        self.barrier_gain = cfg.safety.gamma
        self.age_speed = cfg.control.max_speed if cfg.safety.age_aware else 0.0
        # No entry in use (seq >= 0) was heard before this (a lower bound, inf: none in use):
        # until staleness_s after it, no entry can be stale and the tick skips that pass.
        self._heard_floor = math.inf
        self.seq = 0
        # refused_<kind>_<reason> counters join these at a kind's first refusal
        self.counts = {"sent": 0, "ticks": 0, "late_ticks": 0, "missed_ticks": 0, "message_bytes": 0}
        # law_error_<kind> counters join them at a kind's first error, which also goes into
        # new_law_errors for the driver to report (once per kind)
        self.new_law_errors: list[str] = []
        self.started_at = now
        self.t0: float | None = None  # the run's start, from the supervisor's start command
        self.last_supervisor: float | None = None

    # ---- inputs ---------------------------------------------------------------------------

    def obey(self, command: dict, now: float) -> str | None:
        """Take a decoded command. Returns "crash" or "stop" when the driver must end the robot
        (abruptly or cleanly); every other command changes the mode."""
        self.last_supervisor = now
        cmd = command["cmd"]
        if cmd in ("crash", "stop"):
            return cmd
        if cmd == "start" and self.t0 is None:
            self.t0 = float(command.get("t0", command["t"]))  # the supervisor's, if it says
            self.receiver.measured = True
        if (cmd == "start" and self.mode == "idle") or \
                (cmd == "resume" and self.mode in ("frozen", "silent")):
            self.mode = "run"  # a resume undoes a failure; only the start starts a robot
        elif cmd == "freeze":
            self.mode = "frozen"
        elif cmd == "silent":
            self.mode = "silent"
        return None

    def refuse(self, kind: str, reason: wire.Refusal, count: int = 1) -> None:
        """Count ``count`` messages ("pose" or "cmd") the driver could not decode or trust, by
        reason."""
        key = wire.refusal_key(kind, reason)
        self.counts[key] = self.counts.get(key, 0) + count

    def hear(self, pose: wire.Pose, now: float, decoded: Any = None) -> None:
        """Offer a pose that reached this robot to its network model (range, loss, delay); its
        message, if any, waits with it. ``decoded``: that message decoded already (a driver
        that hands one pose to many robots decodes it once; it arrives immutable)."""
        if abs(now - pose.t) > MAX_CLOCK_GAP_S:  # a send time no clock could have given
            self.refuse("pose", wire.Refusal.CLOCK_GAP)
            return
        # a robot whose own law sends no message reads none: the swarm runs one law
        message = None if pose.message is None or not self.talks else \
            decoded if decoded is not None else wire.decode_message(pose.message)
        if message is wire.Refusal.MESSAGE:
            self.refuse("pose", wire.Refusal.MESSAGE)
            return
        decision = self.receiver.offer(pose.id, pose.seq, pose.t, pose.p, self.pos, now)
        if decision == "queued" and (message is not None or pose.heading is not None):
            self._queued[pose.id, pose.seq] = (message, math.nan if pose.heading is None else pose.heading)

    def take_decided(self, msg: wire.Deliveries, arrived: float, now: float) -> None:
        """Take in at ``now`` what a deciding relay (``netmodel.relay``) delivers to this robot
        in one message, which arrived at ``arrived``: its network model ran at the relay, so
        the poses go straight into the neighbour table (a sender's newest only, and only if
        newer than the table's) and the receiver counts them (``Receiver.take_decided``)."""
        b, available, messages, headings = msg.poses, msg.available, msg.messages, msg.headings
        if any(abs(now - t) > MAX_CLOCK_GAP_S for t in b.t.tolist()):  # scalars: a few poses
            gap = np.abs(now - b.t) > MAX_CLOCK_GAP_S
            self.refuse("pose", wire.Refusal.CLOCK_GAP, int(gap.sum()))
            keep = ~gap
            b, available = wire.PoseBatch(b.ids[keep], b.seqs[keep], b.t[keep], b.p[keep]), available[keep]
            messages = None if messages is None else messages[keep]
            headings = None if headings is None else headings[keep]
        self.receiver.take_decided(b.t, available, arrived, msg.tick, msg.counts, now)
        if not len(b.ids):
            return
        if len(set(b.ids.tolist())) == len(b.ids):  # the usual case: each sender once
            newer = b.seqs > self._nb_seq[b.ids]
            if newer.all():  # and every pose news: taken as they are, without fancy indexing
                self._take_poses(b.ids, b.seqs, b.t, b.p, messages, headings, now)
                return
            pick = np.flatnonzero(newer)
        else:
            order = np.lexsort((b.seqs, b.ids))  # by sender, then seq: a sender's newest last
            ids = b.ids[order]
            pick = order[np.append(ids[1:] != ids[:-1], True)]
            pick = pick[b.seqs[pick] > self._nb_seq[b.ids[pick]]]
        self._take_poses(b.ids[pick], b.seqs[pick], b.t[pick], b.p[pick],
                         None if messages is None else messages[pick],
                         None if headings is None else headings[pick], now)

    def take_few_decided(self, msg: wire.FewDeliveries, arrived: float, now: float) -> bool:
        """:meth:`take_decided` of the usual message in Python scalars
        (``wire.parse_few_deliveries``), when each of its poses is within the clock gap and the
        robot is a point: True. Otherwise it takes nothing and returns False, and the caller
        takes the message as :meth:`take_decided` does. Either way the tables and the counters
        end the same (tested)."""
        ids, seqs, sent, table = msg.ids, msg.seqs, msg.t, self._nb_seq
        if self._nb_centre is not None or not all(abs(now - t) <= MAX_CLOCK_GAP_S for t in sent):
            return False
        self.receiver.take_decided(sent, msg.available, arrived, msg.tick, msg.counts, now)
        picks = range(len(ids))
        if len(set(ids)) != len(ids):  # a relay that fell behind: a sender's newest (the later of equals)
            newest: dict[int, int] = {}
            for k, (i, s) in enumerate(zip(ids, seqs)):
                if i not in newest or s >= seqs[newest[i]]:
                    newest[i] = k
            picks = newest.values()
        heard, sent_at, heading, points, xy = self._nb_heard, self._nb_sent, self._nb_heading, self._nb_xy, msg.xy
        taken = [k for k in picks if seqs[k] > table[ids[k]]]  # news only
        for k in taken:
            i = ids[k]
            table[i], heard[i], sent_at[i], heading[i] = seqs[k], now, sent[k], math.nan
            points[i] = complex(xy[2 * k], xy[2 * k + 1])
        if taken:
            if self.talks:
                self._nb_msg[[ids[k] for k in taken]] = None
            self._heard_floor = min(self._heard_floor, now)
        return True

    def _take_poses(self, ids: np.ndarray, seqs: np.ndarray, sent: np.ndarray, xy: np.ndarray,
                    messages: np.ndarray | None, headings: np.ndarray | None, now: float) -> None:
        """Put poses, at most one per sender and each newer than the table's, into the table."""
        if messages is not None and self.talks:  # each taken pose's message, decoded; junk refused
            decoded = [None if m is None else wire.decode_message(m) for m in messages]
            ok = np.array([m is not wire.Refusal.MESSAGE for m in decoded], dtype=bool)
            if not ok.all():
                self.refuse("pose", wire.Refusal.MESSAGE, int((~ok).sum()))
                ids, seqs, sent, xy = ids[ok], seqs[ok], sent[ok], xy[ok]
                headings = None if headings is None else headings[ok]
                decoded = [m for m, good in zip(decoded, ok) if good]
            self._nb_msg[ids] = _objects(decoded)
        elif self.talks:
            self._nb_msg[ids] = None
        self._nb_heading[ids] = math.nan if headings is None else headings
        if self._nb_centre is not None:
            self._nb_centre[ids] = _centres_xy(np.ascontiguousarray(xy).view(np.complex128).reshape(-1),
                                               self._nb_heading[ids], self.look_ahead)
        self._nb_seq[ids] = seqs
        self._nb_heard[ids] = now
        self._nb_sent[ids] = sent
        self._nb_pos[ids] = xy
        if len(ids):
            self._heard_floor = min(self._heard_floor, now)

    def take(self, now: float) -> None:
        """Move what the network model releases by ``now`` into the neighbour table (a pose
        older than the one already there is ignored)."""
        queued = self._queued
        for d in self.receiver.release(now, self.pos):
            message, heading = queued.pop((d.sender, d.seq), _NO_EXTRAS) if queued else _NO_EXTRAS
            if d.seq > self._nb_seq[d.sender]:
                self._nb_seq[d.sender] = d.seq
                self._nb_heard[d.sender] = now
                self._nb_sent[d.sender] = d.sent_at
                self._nb_pos[d.sender] = d.position
                self._nb_msg[d.sender] = message
                self._nb_heading[d.sender] = heading
                if self._nb_centre is not None:
                    x, y = d.position
                    self._nb_centre[d.sender] = complex(x, y) if heading != heading else \
                        complex(x - self.look_ahead * math.cos(heading), y - self.look_ahead * math.sin(heading))
                self._heard_floor = min(self._heard_floor, now)
        if len(queued) > self.receiver.held():  # knn dropped some at release: forget theirs
            held = self.receiver.held_keys()
            for key in [k for k in queued if k not in held]:
                del queued[key]

    def watchdog(self, now: float) -> str | None:
        """Why the robot must give up (its supervisor has been silent too long), or None."""
        run = self.cfg.run
        quiet = now - (self.last_supervisor or self.started_at)
        limit = run.watchdog_s if self.last_supervisor else run.startup_timeout_s
        if quiet <= limit:
            return None
        return f"no word from the supervisor for {quiet:.1f} s"

    # ---- the control tick -----------------------------------------------------------------

    def tick(self, now: float, dt: float, view: ViewControl | None = None) -> None:
        """Forget stale neighbours; unless idle or frozen, compute the control from the
        neighbours heard and move for ``dt`` seconds, never past the law's target point.

        The control is the law's (``agent.laws``) for a :class:`laws.View` of what the robot
        knows. A law that raises, or returns something unusable (:func:`laws.checked`), leaves
        the robot where it is for this tick, counted by kind; the first traceback of each kind
        goes to the log.

        ``view``: a driver that has computed the controls of many robots at once (the
        simulator, from one tessellation) offers them here; it is asked with this robot's id and
        the neighbours of its view (a mask by id over its table, which the driver shares) and
        answers the control of that view, or None when it has not computed it."""
        self.seq += 1
        self.counts["ticks"] += 1
        staleness = self.cfg.network.staleness_s
        if now - self._heard_floor > staleness:  # else every entry in use is fresh
            self._nb_seq[now - self._nb_heard > staleness] = -1
            fresh = self._nb_heard[self._nb_seq >= 0]
            self._heard_floor = float(fresh.min()) if len(fresh) else math.inf
        if self.mode in ("idle", "frozen"):
            return  # not started, or stopped moving (frozen: keeps talking, reports its last u)
        if self._sensing is not None:  # every tick, whether the law looks or not: runs repeat
            self._draw = float(self._sensing.standard_normal())
        known = self._known()
        ctl = None if view is None else view(self.id, known)
        needed = ctl is None or self.talks or self.reports
        seen = self._view(now, dt, known) if needed else None
        if ctl is None:
            ctl = self._law_control(seen)
        if self.talks:
            self.outgoing = self._law_message(seen)
        if self.reports:
            self.report = self._law_report(seen)
        if ctl is None:  # it stays put, and has no distance to a target to report
            self.u, self.residual = np.zeros(2), math.nan
            return
        if not self.unicycle:
            u = ctl.u if self.keep_clear is None else self._filtered(ctl.u, now, dt, known)
            self.u, self.residual = u, ctl.residual
            self.pos = dynamics.integrate(self.pos, u, dt, self.max_speed, ctl.reach)
            return
        # a unicycle: its position is its look-ahead point, which the law's velocity moves (or
        # (v, omega) of a law that drives); filtered, never carried past the law's reach, limited
        u = dynamics.from_unicycle(*ctl.u.tolist(), self.heading, self.look_ahead) if self.drives else ctl.u
        if self.keep_clear is not None:
            u = self._filtered(u, now, dt, known)
        self.pos, self.heading, v, omega = dynamics.drive(self.pos, self.heading, u, dt, self.look_ahead,
                                                         self.max_speed, self.max_turn_rate, ctl.reach)
        self.u, self.residual = np.array([v, omega]), ctl.residual

    def _filtered(self, u: np.ndarray, now: float, dt: float, known: np.ndarray) -> np.ndarray:
        """The law's ``u``, at most ``control.max_speed`` (the filter acts on what the robot
        would do, as the Robotarium limits before its barrier), through the barrier
        (agent.safety) against the neighbours of ``known`` (a mask by id), its interventions
        counted. The neighbours are taken from the table by their distance, in one pass over
        it (``safety.reach``): first those u could bring too close (usually none: u goes on
        unchanged), then, if one is, those the filtered velocity could; with a thousand
        robots most are neither."""
        speed = math.hypot(*u.tolist())
        if speed > self.max_speed:
            u, speed = u * (self.max_speed / speed), self.max_speed
        x, y = self.pos.tolist()
        if self.unicycle:  # the bodies, behind the positions
            cx, cy = x - self.look_ahead * math.cos(self.heading), y - self.look_ahead * math.sin(self.heading)
            table = self._nb_centre
        else:
            cx, cy, table = x, y, self._nb_xy
        z = table - complex(cx, cy)
        d2 = z.real * z.real + z.imag * z.imag
        widest = self.keep_clear
        if self.age_speed:  # the oldest pose in view is widened most
            widest += self.age_speed * float((now - self._nb_sent[known]).max(initial=0.0))
        gain = min(self.barrier_gain, 1.0 / dt)  # a late tick's longer step (agent.safety)
        near = known & (d2 < safety.reach(speed, gain, widest) ** 2)
        if not near.any():  # no neighbour u could bring too close: the usual tick
            return u
        p = np.array([cx, cy])
        walls = safety.box(self.pos, dt)  # its position's step must stay in Q: clipped, it slides

        def within(near: np.ndarray) -> tuple:
            return (u, p, table[near].view(float).reshape(-1, 2), now - self._nb_sent[near], self.keep_clear,
                    gain, self.age_speed, self.heading, walls)

        if safety.meets(*within(near)):
            return u
        # the answer is within the law's speed of u while every pair is clear; once one
        # overlaps (at its widest) it may be anywhere, and every neighbour in view is kept
        overlap = bool((known & (d2 < widest * widest)).any())
        out = safety.barrier(*within(known if overlap else known & (d2 < safety.reach(2 * speed, gain, widest) ** 2)))
        self.counts["safety_interventions"] = self.counts.get("safety_interventions", 0) + 1
        self.counts["safety_change"] = self.counts.get("safety_change", 0.0) + safety.changed(u, out)
        return out

    def _view(self, now: float, dt: float, known: np.ndarray) -> laws.View:
        """What the robot knows now, for its law: the neighbours of ``known`` (a mask by id)."""
        ids = known.nonzero()[0]  # np.flatnonzero's result, without its Python wrapper
        others = self._nb_xy[known].view(float).reshape(-1, 2)  # in id order
        position = self.pos.copy()
        ages = now - self._nb_sent[known]
        headings = self._nb_heading[known]
        for a in (position, ids, others, ages, headings):
            a.flags.writeable = False
        t = now - (self.started_at if self.t0 is None else self.t0)
        # phi at one point costs ~15 us: only for a law that measures it
        phi = float(self.grid.density(position[None, :])[0]) + self.noise * self._draw if self.senses else math.nan
        told = tuple(self._nb_msg[known]) if self.talks else (None,) * len(ids)
        return laws.View(self.id, t, dt, position, ids, others, ages, self._law_grid, told, phi,
                         self.heading, headings)

    def _law_control(self, view: laws.View) -> control.Control | None:
        """The law's control for this tick's view, or None (counted, the first of a kind
        logged) when it raised or returned something unusable."""
        try:
            return laws.checked(self.law.control(view))
        except laws.LawOutputError as exc:
            self._law_error(exc.kind, f"robot {self.id}: at t = {view.t:.3f} s control.law {exc}")
        except Exception:  # user code: whatever it raises costs this tick, not the run
            self._law_error("raised", f"robot {self.id}: at t = {view.t:.3f} s control.law raised\n"
                                      f"{traceback.format_exc().rstrip()}")
        return None

    def _law_message(self, view: laws.View) -> bytes | None:
        """The law's message for this tick, encoded, or None: it has none, or (counted as a
        ``message`` error, the first logged) it raised, cannot be encoded or is too large."""
        try:
            message = self.law.message(view)
            return None if message is None else wire.encode_message(message, self.message_bytes)
        except wire.MessageError as exc:
            self._law_error("message", f"robot {self.id}: at t = {view.t:.3f} s control.law's message "
                                       f"not sent: {exc}")
        except Exception:  # user code
            self._law_error("message", f"robot {self.id}: at t = {view.t:.3f} s control.law's message "
                                       f"raised\n{traceback.format_exc().rstrip()}")
        return None

    def _law_report(self, view: laws.View) -> dict[str, float]:
        """The law's figures this tick: the finite numbers under names it declared; what else
        it reported is dropped and the tick counted as a ``report`` error (the first logged)."""
        try:
            got = self.law.report(view)
            if not isinstance(got, dict):
                raise TypeError(f"report returned a {type(got).__name__}, not a dict")
        except Exception:  # user code
            self._law_error("report", f"robot {self.id}: at t = {view.t:.3f} s control.law's report "
                                      f"raised\n{traceback.format_exc().rstrip()}")
            return {}
        out, dropped = {}, []
        for name, value in got.items():
            number = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
            if name in self.reports and number and math.isfinite(value):
                out[name] = float(value)
            else:
                dropped.append(name)
        if dropped:
            self._law_error("report", f"robot {self.id}: at t = {view.t:.3f} s control.law's report "
                                      f"dropped {dropped!r} (declared: {list(self.reports)}; finite numbers only)")
        return out

    def _law_error(self, kind: str, text: str) -> None:
        """Count a tick whose law failed this way; the first of each kind is logged, and told
        to the driver (``new_law_errors``)."""
        key = laws.error_key(kind)
        if key not in self.counts:
            self.counts[key] = 0
            self.new_law_errors.append(kind)
            self.log(text)
        self.counts[key] += 1

    # ---- outputs --------------------------------------------------------------------------

    def pose(self, now: float) -> wire.Pose | None:
        """The pose to publish to the other robots now (None while silent); counts it sent."""
        if self.mode == "silent":
            return None
        self.counts["sent"] += 1
        if self.outgoing is not None:
            self.counts["message_bytes"] += len(self.outgoing)
        return wire.Pose(self.id, self.seq, now, (float(self.pos[0]), float(self.pos[1])),
                         message=self.outgoing, heading=self.heading if self.unicycle else None)

    def stop(self) -> None:
        """A clean exit: one last report says so."""
        self.mode = "stopped"
        self.seq += 1

    def counters(self) -> dict[str, int | float]:
        return {**self.receiver.counters(), **self.counts}

    def used(self) -> list[int]:
        """The neighbours the next control step will use."""
        return self.used_ids().tolist()

    def used_ids(self) -> np.ndarray:
        """:meth:`used` as an array of ids: a driver that records every robot's neighbours (the
        simulator) is spared a list of n - 1 Python ints per robot."""
        return self._known().nonzero()[0]

    def _known(self) -> np.ndarray:
        """The neighbours in the table (a mask by id). Under knn only the k nearest of them
        (ties to the lower id), as the topology admits them: one admitted a while ago stays in
        the table until it is stale, though others have come closer since."""
        known = self._nb_seq >= 0
        if self._knn is None or np.count_nonzero(known) <= self._knn:
            return known
        ids = known.nonzero()[0]
        d = np.hypot(*(self._nb_pos[ids] - self.pos).T)
        nearest = np.zeros_like(known)
        nearest[ids[np.lexsort((ids, d))[:self._knn]]] = True
        return nearest


class NeighbourTables:
    """The neighbour tables of ``robots`` robots of a swarm of ``n``: robot i's is row i of each
    array (``seq``: the newest seq taken in, -1 for none; ``heard``: when, -inf for never;
    ``sent``: when that pose was sent; ``pos``: where, and ``xy``, the same memory as one
    complex per entry; ``msg``: the law's message that came with it, decoded, or None). Robots in one process (the simulator) share one, so that poses handed
    to all of them go into every table in one numpy operation per array
    (:func:`take_handed_over`)."""

    def __init__(self, n: int, robots: int | None = None, bodies: bool = False):
        rows = n if robots is None else robots
        self.seq = np.full((rows, n), -1, dtype=np.int64)
        self.heard = np.full((rows, n), -np.inf)
        self.sent = np.zeros((rows, n))
        self.pos = np.zeros((rows, n, 2))
        self.xy = self.pos.view(np.complex128).reshape(rows, n)
        self.msg = np.full((rows, n), None, dtype=object)  # the message that came with that pose
        self.heading = np.full((rows, n), np.nan)  # ... and its heading (NaN: none, a point)
        # ... and, for unicycles (``bodies``), where its body's centre is (one complex each)
        self.centre = np.zeros((rows, n), np.complex128) if bodies else None


def take_handed_over(robots: list[RobotLogic], tables: NeighbourTables, senders: np.ndarray,
                     seqs: np.ndarray, sent_at: float, xy: np.ndarray, admits: np.ndarray,
                     now: float, messages: np.ndarray | None = None,
                     headings: np.ndarray | None = None) -> bool:
    """What :meth:`RobotLogic.take` at ``now`` does for each of ``robots`` (in id order, their
    neighbour tables rows of ``tables``) with poses handed to them all at once: ``senders``
    (in id order) sent at ``sent_at`` with ``seqs``, at ``xy`` (one complex each), robot k
    taking sender j where ``admits[k, j]``; each robot's receiver counts its own
    (``Receiver.released_handed``). The simulator's deterministic network, where a tick's
    poses are released together at their send time plus one fixed delay: each is then its
    sender's newest yet, so no seq is compared. ``messages``: the senders' decoded messages (an
    object array, None where one has none), or None when no law sends any; ``headings``: the
    senders' (unicycles), or None (points). Returns whether
    every table was written whole (every robot took every other robot's pose)."""
    rows = np.array([r.id for r in robots], dtype=np.int64)
    n = tables.seq.shape[1]
    everyone = len(rows) == len(senders) == n  # the whole swarm, in id order: no gather
    # ... and each robot takes every other's (a full topology): whole rows, the diagonal (a
    # robot's own entry, never written) put back, at half the cost of a masked copy
    full = everyone and np.count_nonzero(admits) == n * (n - 1)
    where = None if everyone else np.ix_(rows, senders)
    columns = [(tables.seq, seqs), (tables.heard, now), (tables.sent, sent_at), (tables.xy, xy)]
    if messages is not None:
        columns.append((tables.msg, messages))
    if headings is not None:
        columns.append((tables.heading, headings))
        if tables.centre is not None:  # each sender's centre, once for all its receivers
            columns.append((tables.centre, _centres_xy(xy, headings, robots[0].look_ahead)))
    for table, values in columns:
        if full:
            own = table.diagonal().copy()
            table[...] = values
            np.fill_diagonal(table, own)
        elif everyone:
            np.copyto(table, values, where=admits)
        else:
            block = table[where]
            np.copyto(block, values, where=admits)
            table[where] = block
    delay = now - sent_at
    for robot, k in zip(robots, [n - 1] * n if full else admits.sum(axis=1).tolist()):
        robot.receiver.released_handed(k, delay)
        if k:
            robot._heard_floor = min(robot._heard_floor, now)
    return full


def _centres_xy(xy: np.ndarray, headings: np.ndarray, look_ahead: float) -> np.ndarray:
    """``dynamics.centres`` of points given as one complex each, as one complex each."""
    return dynamics.centres(xy.view(float).reshape(-1, 2), headings, look_ahead).view(np.complex128).reshape(-1)


_NO_EXTRAS = (None, math.nan)  # a queued pose's message and heading when it had neither


def _objects(items: list) -> np.ndarray:
    """``items`` as a 1-d object array, each item whole (numpy would take tuples and arrays
    of one shape for another dimension)."""
    out = np.empty(len(items), dtype=object)
    for i, item in enumerate(items):
        out[i] = item
    return out
