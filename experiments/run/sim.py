"""``swarm sim``: every robot's own logic in one process, on a simulated clock, through the same
network model as ``swarm run``.

Each robot is an ``agent.logic.RobotLogic``, the code a robot process runs, with its own
``netmodel`` receiver (topology, loss, delay and jitter, reordering, seeded loss and delay
streams per link), neighbour table and staleness; only the transport differs: a published pose
is handed to every other robot's receiver at once instead of through zenoh and a router. Time
advances by events:

* the supervisor's samples at multiples of ``1 / run.metrics_hz``: failures whose time has come
  are injected, H_alpha, positions, neighbour sets and counters recorded, convergence judged
  (``supervisor.convergence``, on the residuals the robots report);
* the robots' control ticks at multiples of ``1 / control.rate_hz``, all in phase. At a tick a
  robot first takes in what its receiver released since its previous tick, each message at the
  poll instant a robot process would have taken it in (the first multiple of
  ``network.poll_ms`` after the previous tick at or after its release time, so measured delays
  include the polling granularity as they do in a robot process without ``--relay``; a relayed
  robot stamps arrivals and measures none), then obeys the commands sent to it
  by then, then steps, and every robot publishes after all have stepped.

A sample and a tick at the same instant happen in that order: the supervisor sees the positions
of the previous tick, and a command sent at that instant is obeyed at that tick. Crash and stop
are detected at once (a process's liveliness token goes within milliseconds), freeze and silent
from the robot's report at that tick. Before t = 0 the robots publish while idle, for as long as
the network needs to fill their neighbour tables (as robot processes do while the supervisor
waits for all of them); their delays are measured from the start on, as a robot process's.

Delivery is vectorised (``bulk``, the default): the topology is decided for every pair of robots
at once (``netmodel.topology.admit_matrix``), out-of-range poses are counted without a call per
message, and on a deterministic link (no loss, one fixed delay, not ``knn``) a tick's admitted
poses are held here and released to every robot together, into the rows of the swarm's
neighbour tables (``agent.logic.NeighbourTables``, ``take_handed_over``) in one numpy operation
per table, each receiver told only how many. Every other pose is offered one by one, as a robot
process does. Both paths give the same run directory (``tests/test_sim.py`` checks it); ``knn``
ranks per message, so it stays O(n^2) calls per tick.

Under a law with a batched path (``control_all``, the Voronoi law's one tessellation of the
swarm) a robot takes its step from that batch when it is its own (``_batchable``): it knows
every robot where it is (any such law), or, under the built-in Voronoi law, its view's cell is
its cell of the whole swarm, which the points in which the two differ show (the radius of
security, then the cell's vertices). Such steps agree with each robot's own to rounding
(``batch = False``; ``tests/test_sim.py``), so a run directory may differ from one where every
robot computed its own in the last bits of its floats.

What a step costs beyond its geometry: ``benchmarks/sim.py`` prints a step's CPU time against
``control.all_controls`` + ``control.cost`` for the same positions, in the same run, against the
geometry the step itself did, and where a tick and a sample go. With the Voronoi law a step
measured 1.6 times that reference at 100 robots on the full topology, 1.8 at 1000, and 1.9 at
100 robots with ``network.range = 0.3`` (docs/benchmarks.md, rows ``sim-100-full``,
``sim-1000-full``, ``sim-100-range``): the rest is each robot's own Python (its tick and pose,
~10 us a robot at 100), the swarm's neighbour tables written and read every tick (n^2 entries:
~6 ms at 1000), the trajectory rows (4 MB a sample at 1000 on the full topology) and the
recording.

On the full topology with an ideal link every robot hears every other's latest pose at each
tick, so the run is the paper's full-knowledge controller. Same seed and config give the same
run directory, byte for byte, except ``recording.rrd`` (rerun draws its chunk ids at random).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from swarm_emulator.agent import control, dynamics, laws, voronoi
from swarm_emulator.agent.density import Grid, density_from_config
from swarm_emulator.agent.logic import NeighbourTables, RobotLogic, ViewControl, take_handed_over
from swarm_emulator.experiments import config as config_mod
from swarm_emulator.netmodel import wire
from swarm_emulator.netmodel.link import merge_counters
from swarm_emulator.netmodel.topology import admit_matrix, topology_from_config
from swarm_emulator.supervisor import fidelity
from swarm_emulator.supervisor.convergence import Convergence
from swarm_emulator.supervisor.records import (EventLog, FailureBook, RunRecords, message_fields,
                                               run_summary, write_json)
from swarm_emulator.supervisor.sampling import Sampler
from swarm_emulator.supervisor.settings import REPORTED_FAILURES

EPS = 1e-9  # simulated times are sums of periods: compare them with this slack


def simulate(cfg: config_mod.Config, run_dir: Path, *, bulk: bool = True, batch: bool = True,
             view: str | None = None) -> dict:
    """Run the scenario to convergence or ``run.duration_s``; returns the summary it wrote.

    ``bulk = False`` offers every pose to every receiver one by one, as robot processes do; the
    default takes the same decisions in bulk (module docstring), with the same run directory.
    ``batch = False`` has every robot compute its own step, as robot processes do; the default
    gives the Voronoi steps of robots whose view has their cell of the whole swarm from one
    tessellation (``_batchable``), the same to rounding. ``view``: a live viewer's gRPC URL
    (``supervisor.view``), streamed the recording as it is made."""
    run_dir = Path(run_dir)
    control.tune_allocator()
    config_mod.save(cfg, run_dir / "config.toml")
    records = RunRecords(run_dir, laws.report_names(laws.law_class(cfg.control.law)),
                         cfg.swarm.dynamics == "unicycle", view=view)
    events = EventLog(run_dir / "events.jsonl")
    try:
        summary = _Simulation(cfg, records, events, bulk, batch, run_dir / "logs").run()
    finally:
        records.close()
        events.close()
    summary.update(records.view_summary())
    write_json(run_dir / "summary.json", summary)
    return summary


def _plainly_usable(controls: list) -> set[int]:
    """The indices of the batched controls that ``laws.checked`` returns as they are: as the
    built-in laws return them (a float64 u of shape (2,), finite and far below ABSURD_SPEED, a
    residual that is a distance or NaN, a reach >= 0), tested all at once. Any other goes
    through ``checked`` itself."""
    plain = [k for k, c in enumerate(controls)
             if type(c) is control.Control and type(c.u) is np.ndarray and c.u.dtype == np.float64
             and c.u.shape == (2,) and type(c.residual) is float and type(c.reach) is float]
    if not plain:
        return set()
    U = np.array([controls[k].u for k in plain])
    residual = np.array([controls[k].residual for k in plain])
    reach = np.array([controls[k].reach for k in plain])
    with np.errstate(invalid="ignore"):
        fine = (np.isfinite(U).all(axis=1)
                & ((residual != residual) | ((residual >= 0) & (residual < math.inf)))
                & (np.hypot(U[:, 0], U[:, 1]) <= laws.ABSURD_SPEED / 2) & (reach >= 0))
    return {k for k, ok in zip(plain, fine.tolist()) if ok}


class _Simulation:
    def __init__(self, cfg: config_mod.Config, records: RunRecords, events: EventLog,
                 bulk: bool = True, batch: bool = True, logs: Path | None = None):
        self.cfg, self.records, self.events, self.bulk, self.batch = cfg, records, events, bulk, batch
        self.logs = logs  # logs/robot-<id>.log, made when a robot has something to say
        self.law = laws.make_law(cfg)  # the supervisor's: its cost, and its batched controls
        self.topology = topology_from_config(cfg.network)
        self.grid = grid = Grid(cfg.environment.resolution, density_from_config(cfg.environment))
        self.dt = 1.0 / cfg.control.rate_hz
        self.poll = cfg.network.poll_ms / 1e3
        net = cfg.network
        warm_up = max(net.staleness_s, (net.latency_ms + 5 * net.jitter_ms) / 1e3 + 2 * self.dt)
        self.first_tick = -math.ceil(warm_up / self.dt - EPS)
        t_start = self.first_tick * self.dt
        n = cfg.swarm.n_robots
        # every robot's neighbour table a row of one swarm's (take_handed_over)
        self.tables = NeighbourTables(n, bodies=cfg.swarm.dynamics == "unicycle")
        self.robots = {i: RobotLogic(cfg, i, t_start, grid, log=self._logger(i), tables=self.tables)
                       for i in range(n)}
        # on a deterministic network (no loss, one fixed delay, not knn), delivering in bulk:
        # each tick's admitted poses, held here until their release (_HandOver)
        self.handed = deque() if bulk and self.robots and self.robots[0].receiver.deterministic \
            else None
        self._written_whole: _HandOver | None = None  # this tick's take, if it wrote every table
        # the neighbours each robot used at the previous sample, and the tables' mask then
        self._used_ids = {i: np.zeros(0, np.int64) for i in self.robots}
        self._known_before = np.zeros((n, n), dtype=bool)
        self.gone: dict[int, RobotLogic] = {}  # crashed or stopped: their counters still count
        self.commands: dict[int, list[dict]] = {i: [] for i in self.robots}
        self.book = FailureBook(events)
        self.pending = sorted(cfg.failures, key=lambda f: f.at_s)
        self.conv = Convergence(cfg.run.tolerance, cfg.run.settle_s)
        self.sampler = Sampler(laws.scenario_cost(self.law, cfg), grid, records, cfg.swarm.radius,
                               lambda t, i, j, depth, at: events.write("collision", t, robots=[i, j],
                                                                       depth=depth, at=at),
                               dynamics.look_ahead(cfg))
        self.ticks = 0

    def run(self) -> dict:
        cfg = self.cfg
        self.events.write("run_start", 0.0, robots=len(self.robots))
        k, j = self.first_tick, 0
        converged = False
        while True:
            t_tick, t_sample = k / cfg.control.rate_hz, j / cfg.run.metrics_hz
            if t_sample <= t_tick + EPS:
                if self._sample(t_sample, j) and not self.pending and not self.book.awaiting:
                    converged = True
                    break
                if t_sample >= cfg.run.duration_s - EPS or not self.robots:
                    break
                j += 1
            else:
                self._tick(t_tick, k >= 0)
                k += 1
        t_end = j / cfg.run.metrics_hz
        self.events.write("run_end", t_end, converged=converged, interrupted=False, failed=None)
        totals = merge_counters([r.counters() for r in (*self.robots.values(), *self.gone.values())])
        t_converged = self.conv.t_converged if converged else None
        return run_summary(
            "sim", cfg, self.sampler.H_initial, self.sampler.H, t_converged, t_end,
            {i: r.pos for i, r in self.robots.items()},
            **message_fields(totals), malformed_truth=0, **self.book.summary(), lost=[],
            rejoined=[], interrupted=False, failed=None, law_final=dict(self.records.final),
            **self.sampler.contacts.summary(),
            convergence_note=self.sampler.convergence_note(converged),
            fidelity=fidelity.simulated(), steps=self.ticks)

    def _logger(self, i: int):
        """Robot i's log, as a robot process has one (``logs/robot-<i>.log``), opened when it
        first has something to say (its law's errors)."""
        def log(text: str) -> None:
            if self.logs is None:
                return
            self.logs.mkdir(exist_ok=True)
            with open(self.logs / f"robot-{i}.log", "a") as fh:
                fh.write(text + "\n")
        return log

    # ---- the robots -----------------------------------------------------------------------

    def _tick(self, t: float, started: bool) -> None:
        """Every robot takes in; each obeys and steps; then every robot publishes."""
        if started:
            self.ticks += 1
        if self.handed is not None:
            self._take_handed(t)
        else:
            for robot in self.robots.values():
                self._take_polled(robot, t)
        view = self._batched_views() if self.batch else None  # what robots now know
        for i, robot in list(self.robots.items()):
            for cmd in self.commands[i]:
                action = robot.obey(cmd, t)
                if action is not None:  # crash or stop: the process is gone
                    if action == "stop":
                        robot.stop()
                    self.gone[i] = self.robots.pop(i)
                    self.book.detected(i, t, "liveliness", ("crash", "stop"))
                    break
            self.commands[i].clear()
            if i not in self.robots:
                continue
            robot.tick(t, self.dt, view)
            while robot.new_law_errors:
                self.events.write("law_error", t, robot=i, kind=robot.new_law_errors.pop(0))
            if robot.mode in ("frozen", "silent"):
                self.book.detected(i, t, "telemetry", (REPORTED_FAILURES[robot.mode],))
        poses = [p for robot in self.robots.values() if (p := robot.pose(t)) is not None]
        if self.bulk:
            self._deliver(poses, t)
            return
        for pose in poses:
            for r, other in self.robots.items():
                if r != pose.id:
                    other.hear(pose, t)

    def _batched_views(self) -> ViewControl | None:
        """For a law with a batched path (``control_all``: the Voronoi law's one tessellation of
        the swarm instead of a cell per robot): the controls of every robot whose view the
        batched step is right for (``_batchable``), read off the swarm's neighbour tables after
        this tick's takes. Any other robot, or one whose batched control is unusable, computes
        its own step (None)."""
        if not callable(getattr(self.law, "control_all", None)) or len(self.robots) < 2:
            return None
        robot = next(iter(self.robots.values()))
        if robot.talks or robot.reports or robot.senses:  # its control may keep what those say
            return None
        ids = np.fromiter(self.robots, np.int64, len(self.robots))  # in id order
        P = np.array([r.pos for r in self.robots.values()], float)
        index = {i: k for k, i in enumerate(self.robots)}  # robot id -> its row here
        controls: list = []
        usable: set[int] = set()
        batchable: list[tuple[list[bool], list[int]]] = []  # found at the first ask

        def lookup(i: int, known: np.ndarray) -> control.Control | None:
            if not batchable:
                batchable.append(self._batchable(ids, P))
            k = index[i]
            ok, size = batchable[0]
            # its tick's staleness pass may since have forgotten some: the view it brings
            if not ok[k] or np.count_nonzero(known) != size[k]:
                return None
            if not controls:
                try:
                    batched = list(self.law.control_all(P, self.grid) or [])
                except Exception:  # a user's batched path: each robot's own step then counts it
                    batched = []
                controls.extend(batched if len(batched) == len(ids) else [None] * len(ids))
                usable.update(_plainly_usable(controls))
            if k in usable:
                return controls[k]
            try:
                return laws.checked(controls[k]) if controls[k] is not None else None
            except laws.LawOutputError:
                return None  # the robot's own step finds and counts what is wrong

        return lookup

    def _batchable(self, ids: np.ndarray, P: np.ndarray) -> tuple[list[bool], list[int]]:
        """For each alive robot (``ids``, at ``P``): whether the batched step is its own, and
        the size of its view then, in a few passes over the neighbour tables. Any law: the
        robot knows every other robot there, where it is, and no robot that is gone (its own
        entry is never written), for ``control_all`` is the full-knowledge step. The built-in
        Voronoi law: its view's cell is its cell of the whole swarm (``_cell_in_view``), the
        points its view has and the swarm has not (robots gone, or heard where they were) and
        those the swarm has and its view has not (robots not heard, or since moved)."""
        m, n = len(ids), self.cfg.swarm.n_robots
        h = self._written_whole
        if h is not None and m == n and (h.xy.view(float).reshape(-1, 2) == P).all():
            # this tick's hand-over wrote every table whole: each holds every other robot
            # where it is
            return [True] * m, [m - 1] * m
        rows = np.arange(m)
        seq = self.tables.seq if m == n else self.tables.seq[ids]
        size = np.count_nonzero(seq >= 0, axis=1)
        ghost = np.zeros((m, 0), dtype=bool)
        if m < n:
            gone = np.setdiff1d(np.arange(n), ids)
            ghost = seq[:, gone] >= 0  # robots gone it still knows
            seq = seq[:, ids]
        where = self.tables.xy[np.ix_(ids, ids)] if m < n else self.tables.xy
        # as complex numbers (-0.0 == 0.0 still): 7x faster than pairs of floats and any()
        stale = (seq >= 0) & (where != P.view(np.complex128).reshape(-1))
        missing = seq < 0  # robots there it has no pose of
        missing[rows, rows] = False
        full = ~(missing.any(axis=1) | stale.any(axis=1) | ghost.any(axis=1))
        if full.all() or type(self.law) is not laws.Voronoi:
            return full.tolist(), size.tolist()
        # the points in which its view and the swarm differ, as (robot, point) pairs; of the
        # robots where they are, only those within the radius of security can matter
        x, y = P[:, 0], P[:, 1]
        d2 = (x[None, :] - x[:, None]) ** 2 + (y[None, :] - y[:, None]) ** 2
        close = d2 <= 4 * voronoi.tessellate(P).reach2(P)[:, None] * (1 + 1e-9)
        k_true, j_true = np.nonzero((missing | stale) & close)
        k_old, j_old = np.nonzero(stale)
        k_ghost, j_ghost = np.nonzero(ghost)
        k = np.concatenate([k_true, k_old, k_ghost])
        heard = self.tables.xy[ids[k_ghost], gone[j_ghost]] if len(k_ghost) else np.zeros(0, complex)
        points = np.concatenate([P[j_true], where[k_old, j_old].view(float).reshape(-1, 2),
                                 heard.view(float).reshape(-1, 2)])
        return (full | self._cell_in_view(P, k, points)).tolist(), size.tolist()

    @staticmethod
    def _cell_in_view(P: np.ndarray, k: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Whether each robot's Voronoi cell of the whole swarm at ``P`` (``voronoi.tessellate``)
        is also its cell among the robots of its view, given as the points in which the two
        differ: robot ``k[i]``'s view has ``points[i]`` and the swarm has not, or the other way
        round. It is, if no such point touches the cell: then the points both share already
        give the cell (one the swarm has cuts it only along an edge, whose two vertices are as
        near to that point as to the robot), and one the view has cuts nothing off it. A
        point touches the cell if it is within twice the cell's farthest vertex (the radius of
        security) and some vertex is no nearer to the robot than to it, with a margin for the
        vertices' rounding (which can only make it say no more often). A cell of fewer than
        three vertices (robots at one point) is never taken."""
        cells = voronoi.tessellate(P)
        reach2 = cells.reach2(P)
        d2 = ((points - P[k]) ** 2).sum(axis=1)
        near = d2 <= 4 * reach2[k] * (1 + 1e-9)
        k, points = k[near], points[near]
        x, y = cells.x[k], cells.y[k]
        nearer = ((x - points[:, :1]) ** 2 + (y - points[:, 1:]) ** 2) \
            - ((x - P[k, :1]) ** 2 + (y - P[k, 1:]) ** 2)
        vertex = np.arange(x.shape[1]) < cells.count[k, None]
        touches = np.where(vertex, nearer, np.inf).min(axis=1, initial=np.inf) <= 1e-9 * reach2[k]
        ok = cells.count >= 3
        ok[k[touches]] = False
        return ok

    def _deliver(self, poses: list, t: float) -> None:
        """Hand a tick's poses to every robot's receiver, the topology decided for all pairs at
        once: out-of-range poses are only counted; on a deterministic network the rest are
        held for every robot together (``_take_handed``), otherwise each admitted pose is heard
        on its own, in publishing order."""
        if not poses:
            return
        robots = list(self.robots.values())
        # each message decoded once for all its receivers (it arrives immutable); None: the law
        # sends none (a law that does writes every pose's, None or not, over the last one's)
        messages = None
        if robots and robots[0].talks:
            messages = np.empty(len(poses), dtype=object)
            for j, p in enumerate(poses):
                messages[j] = None if p.message is None else wire.decode_message(p.message)
        headings = np.array([p.heading for p in poses], float) if robots and robots[0].unicycle else None
        ids = np.array([p.id for p in poses])
        seqs = np.array([p.seq for p in poses])
        where = np.array([p.p for p in poses], dtype=float).reshape(-1, 2)
        xy = where.view(np.complex128).reshape(-1)  # a pose per element: fast to index
        own = np.array([r.pos for r in robots], dtype=float).reshape(-1, 2)
        receivers = np.array([r.id for r in robots])
        admits = admit_matrix(self.topology, receivers, ids, own, where)
        # a robot does not hear itself: find each receiver's own pose among the senders
        column = np.full(self.cfg.swarm.n_robots, -1)
        column[ids] = np.arange(len(ids))
        own_col = column[receivers]
        others = len(ids) - (own_col >= 0)
        if admits is None:  # decided per message (knn)
            for row, robot in enumerate(robots):
                for j in range(len(poses)):
                    if j != own_col[row]:
                        robot.hear(poses[j], t, None if messages is None else messages[j])
            return
        publishing = np.flatnonzero(own_col >= 0)
        admits[publishing, own_col[publishing]] = False
        admitted = admits.sum(axis=1)
        refused = (others - admitted).tolist()
        if self.handed is not None:  # released together at t + the fixed delay
            for robot, k, refused_k in zip(robots, admitted.tolist(), refused):
                robot.receiver.handed_over(k, refused_k)
            self.handed.append(_HandOver(t + robots[0].receiver.fixed_delay, receivers, ids, seqs,
                                         t, xy, admits, messages, headings))
            return
        # every receiver's admitted poses, row by row in publishing order (a boolean mask over
        # the broadcast column numbers: a tenth of the cost of np.nonzero), cut by receiver
        bounds = np.concatenate([[0], np.cumsum(admitted)]).tolist()
        cols = np.broadcast_to(np.arange(len(poses)), admits.shape)[admits].tolist()
        for row, robot in enumerate(robots):
            robot.receiver.out_of_range(refused[row])
            for j in cols[bounds[row]:bounds[row + 1]]:
                robot.hear(poses[j], t, None if messages is None else messages[j])

    def _take_handed(self, t: float) -> None:
        """The hand-overs released since the previous tick, each taken in by every robot still
        there at the poll instant that would have taken it in (as ``_take_polled``)."""
        previous = t - self.dt
        self._written_whole = None
        while self.handed and self.handed[0].release <= t + EPS:
            h = self.handed.popleft()
            polls = max(1, math.ceil((h.release - previous) / self.poll - EPS))
            now = max(h.release, min(previous + polls * self.poll, t))
            alive = np.array([r in self.robots for r in h.receivers.tolist()])
            rows = np.flatnonzero(alive) if not alive.all() else slice(None)
            robots = [self.robots[r] for r in h.receivers[rows].tolist()]
            whole = take_handed_over(robots, self.tables, h.senders, h.seqs, h.sent_at, h.xy,
                                     h.admits[rows], now, h.messages, h.headings)
            self._written_whole = h if whole else None

    def _take_polled(self, robot: RobotLogic, t: float) -> None:
        """Deliveries released since the previous tick, each at the poll instant that would
        have taken it in (the last poll of a period is the next tick itself)."""
        previous = t - self.dt
        while (due := robot.receiver.next_release()) is not None and due <= t + EPS:
            polls = max(1, math.ceil((due - previous) / self.poll - EPS))
            # never before ``due``: the EPS slack may put the poll a rounding error ahead of it,
            # and a take that releases nothing would loop here for ever (a latency of 150 ms did)
            robot.take(max(due, min(previous + polls * self.poll, t)))

    # ---- the supervisor -------------------------------------------------------------------

    def _sample(self, t: float, index: int) -> bool:
        """Inject failures due, record the state, and say whether the run has converged."""
        cfg = self.cfg
        if index == 0:
            for i in self.robots:
                self.commands[i].append({"cmd": "start", "t": t})
        while self.pending and self.pending[0].at_s <= t + EPS:
            self._inject(self.pending.pop(0), t)
            self.conv = Convergence(cfg.run.tolerance, cfg.run.settle_s)
        pos = {i: r.pos.copy() for i, r in sorted(self.robots.items())}
        residuals = {i: r.residual for i, r in self.robots.items() if r.mode != "frozen"}
        self.sampler.sample(t, pos, residuals, self._used(), self._sampled_counters(),
                            reports={i: r.report for i, r in self.robots.items()} if self.records.reports else None,
                            headings={i: r.heading for i, r in self.robots.items()} if self.sampler.look_ahead else None)
        return self.conv.update(t, residuals)

    def _used(self) -> dict[int, np.ndarray]:
        """Each alive robot's ``RobotLogic.used_ids()``, read off the swarm's tables at once
        (a neighbour is used when its entry holds a pose, except under knn, where each robot
        ranks its own). A robot whose set did not change since the previous sample gets the
        same read-only array again, which the records then need not compare."""
        if self.cfg.network.topology == "knn":
            return {i: r.used_ids() for i, r in self.robots.items()}
        known = self.tables.seq >= 0
        changed = (known != self._known_before).any(axis=1)
        self._known_before = known
        for i in np.flatnonzero(changed).tolist():
            used = self._used_ids[i] = known[i].nonzero()[0]
            used.flags.writeable = False  # so that the records may know it by its identity
        return {i: self._used_ids[i] for i in self.robots}

    def _sampled_counters(self) -> dict:
        """What a sample's metrics row reads of ``merge_counters`` over every robot, alive or
        gone (the message counts, the delay sums and histogram): the same values, summed in
        the same order (floats too, left to right from 0), from each receiver's
        ``Receiver.sampled`` instead of a dict of all its counters."""
        sent = delivered = lost = out_of_range = n = 0
        total = squares = 0
        hist: dict[str, int] = {}
        for r in (*self.robots.values(), *self.gone.values()):
            d, dl, dr, dn, ds, dss, h = r.receiver.sampled()
            sent += r.counts["sent"]
            delivered += d
            lost += dl
            out_of_range += dr
            n += dn
            total = total + ds
            squares = squares + dss
            for k, v in h.items():
                hist[k] = hist.get(k, 0) + v
        return {"sent": sent, "delivered": delivered, "dropped_loss": lost,
                "dropped_range": out_of_range, "delay_n": n, "delay_sum": total,
                "delay_sumsq": squares, **hist}

    def _inject(self, failure, t: float) -> None:
        for r in failure.robots:
            if self.book.inject(r, failure.mode, t, r in self.robots, self.records.recording):
                self.commands[r].append({"cmd": failure.mode, "t": t})


@dataclass(frozen=True, slots=True)
class _HandOver:
    """A tick's poses on a deterministic network, held until ``release`` (their send time
    ``sent_at`` + the fixed delay): ``admits[k, j]`` says whether receiver ``receivers[k]``
    takes sender ``senders[j]``'s (seq ``seqs[j]``, at ``xy[j]``, one complex, with the decoded
    message ``messages[j]``; None: no pose of the tick carried one; and heading ``headings[j]``,
    None for points)."""

    release: float
    receivers: np.ndarray
    senders: np.ndarray
    seqs: np.ndarray
    sent_at: float
    xy: np.ndarray
    admits: np.ndarray
    messages: np.ndarray | None
    headings: np.ndarray | None
