"""The run directory's format: its writers and readers, shared by every backend and tool.

The supervisor (``swarm run``) and the simulator (``swarm sim``) write a run directory through
:class:`RunRecords`, :class:`EventLog` and :func:`write_json`; the runner's progress line, the
figures, the sweeps and the tests read it back with the ``read_*`` functions and
:func:`last_metrics_row`. Nothing else knows the files' layout.

* ``metrics.csv`` (:data:`METRICS_COLUMNS`), ``trajectories.csv`` (:data:`TRAJECTORY_COLUMNS`):
  flushed row by row, so a run that is killed keeps everything it measured up to that moment;
* ``events.jsonl``: one JSON object per line, flushed line by line;
* a write that fails (a full disk, a file-size limit) raises :class:`WriteError`, one line
  naming the file, and leaves the file ending with its last complete row or line;
* ``summary.json``: written once, atomically (:func:`run_summary` has the fields both backends
  share);
* ``recording.rrd``: the same data for the rerun viewer.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from swarm_emulator.agent.laws import ERROR_KINDS, error_key
from swarm_emulator.netmodel import wire
from swarm_emulator.netmodel.link import delay_mean_std, delay_percentile, delay_percentiles
from swarm_emulator.supervisor import view as view_mod

METRICS_COLUMNS = (
    "t", "H_alpha", "n_alive", "max_speed", "max_residual",
    "sent", "delivered", "dropped_loss", "dropped_range", "delay_mean_ms", "delay_std_ms",
    "delay_p50_ms", "delay_p99_ms", "message_bytes", "min_distance", "collisions",
)
# neighbors: the ids a robot used in its last control step (space separated; sim: everyone)
TRAJECTORY_COLUMNS = ("t", "id", "x", "y", "neighbors")
# message_bytes: the bytes of the laws' messages the robots sent with their poses
COUNTERS = ("sent", "delivered", "dropped_loss", "dropped_range", "message_bytes")


class WriteError(OSError):
    """A record could not be written (a full disk, a file-size limit); the message is one line
    naming the file. What was written before stays readable: the file is cut back to its last
    complete line."""


def _cannot(what: str, path: Path, exc: OSError) -> WriteError:
    return WriteError(f"{path}: cannot {what} ({exc.strerror or exc}); what was written before is kept")


class _Lines:
    """A file written by whole lines: each flush writes what was added since, and a flush that
    fails (ENOSPC, EFBIG) cuts the file back to where the previous one ended, so a reader never
    meets a torn line, and raises :class:`WriteError`. Unbuffered, in append mode: a cut-back
    file continues at its new end."""

    def __init__(self, path: Path, append: bool = False):
        self.path = path
        try:
            if not append:
                open(path, "wb").close()
            self._file = open(path, "ab", buffering=0)
        except OSError as exc:
            raise _cannot("create", path, exc) from None
        self._good = self._file.seek(0, os.SEEK_END)  # bytes known to end with a whole line
        self._pending: list[str] = []

    def add(self, text: str) -> None:
        self._pending.append(text)

    def flush(self) -> None:
        if not self._pending:
            return
        data = memoryview("".join(self._pending).encode())
        self._pending.clear()
        size = len(data)
        try:
            while data:  # a write may take only part (the last bytes below a limit)
                data = data[self._file.write(data):]
        except OSError as exc:
            try:
                os.ftruncate(self._file.fileno(), self._good)
            except OSError:
                pass  # a device (/dev/full) cannot be cut; a file on a full disk can
            raise _cannot("write", self.path, exc) from None
        self._good += size

    def close(self) -> None:
        try:
            self.flush()
        finally:
            self._file.close()


class CsvLog:
    """A CSV file with a fixed header, flushed after every row (or every batch of rows);
    ``append`` continues a file that has that header already. A full disk raises
    :class:`WriteError` and leaves the rows flushed before it intact."""

    def __init__(self, path: Path, columns: tuple[str, ...], append: bool = False):
        self.columns = columns
        continued = append and path.exists() and path.stat().st_size > 0
        self._out = _Lines(path, append=continued)
        self._text = io.StringIO()
        self._writer = csv.writer(self._text)  # csv's quoting and \r\n, into a string
        if not continued:
            self._write(columns)
            self.flush()

    def _write(self, cells) -> None:
        self._writer.writerow(cells)
        self._out.add(self._text.getvalue())
        self._text.seek(0)
        self._text.truncate()

    def row(self, flush: bool = True, **values) -> None:
        self._write([_fmt(values.get(c, "")) for c in self.columns])
        if flush:
            self.flush()

    def plain_row(self, cells: list[str]) -> None:
        """Add a row (unflushed) of two or more cells already written as text that needs no
        quoting (no comma, quote or line break: numbers, ids separated by spaces), exactly as
        csv.writer writes it, but without its pass over every character: that pass was most
        of a trajectory row's cost when the row lists 999 neighbour ids."""
        self._out.add(",".join(cells) + "\r\n")

    def plain_rows(self, text: str) -> None:
        """Add rows (unflushed) already joined as :meth:`plain_row` writes each."""
        self._out.add(text)

    def flush(self) -> None:
        self._out.flush()

    def close(self) -> None:
        self._out.close()


def _fmt(v):
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ""
    return v


class EventLog:
    """events.jsonl: one JSON object per line (failures injected and detected, run milestones),
    flushed line by line; a full disk raises :class:`WriteError`, the lines before stay."""

    def __init__(self, path: Path):
        self._out = _Lines(path)

    def write(self, event: str, t: float, **fields) -> None:
        self._out.add(json.dumps({"event": event, "t": round(t, 6), **fields}) + "\n")
        self._out.flush()

    def close(self) -> None:
        self._out.close()


class FailureBook:
    """The failures of a run as both backends record them: each injection (or its skip, for a
    robot already gone) in events.jsonl and the recording, the ones still awaiting detection,
    and each detection with its latency."""

    def __init__(self, events: EventLog):
        self.events = events
        self.awaiting: dict[int, tuple[str, float]] = {}  # robot -> mode, t injected
        self.detections: list[dict] = []

    def inject(self, robot: int, mode: str, t: float, alive: bool, recording: Recording) -> bool:
        """Record the injection at ``t``; True when the robot is alive and must be told."""
        if not alive:
            self.events.write("failure_skipped", t, robot=robot, mode=mode, reason="not alive")
            return False
        self.events.write("failure_injected", t, robot=robot, mode=mode)
        recording.log_event(t, f"robot {robot}: {mode} injected")
        self.awaiting[robot] = (mode, t)
        return True

    def detected(self, robot: int, t: float, by: str, expected: tuple[str, ...]) -> bool:
        """Record a detection if ``robot`` awaits one of the ``expected`` failures; whether so."""
        if robot not in self.awaiting or self.awaiting[robot][0] not in expected:
            return False
        mode, t_injected = self.awaiting.pop(robot)
        latency = t - t_injected
        self.events.write("failure_detected", t, robot=robot, mode=mode, by=by,
                          latency_s=round(latency, 6))
        self.detections.append({"robot": robot, "mode": mode, "injected_at": t_injected,
                                "detected_at": t, "latency_s": latency, "by": by})
        return True

    def summary(self) -> dict:
        return {"failures": self.detections, "undetected": sorted(self.awaiting)}


def write_json(path: Path, data: dict) -> None:
    """Write atomically: the file is whole or absent (a full disk raises :class:`WriteError`)."""
    tmp = path.with_suffix(".tmp")
    try:
        tmp.write_text(json.dumps(data, indent=2, sort_keys=False) + "\n")
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise _cannot("write", path, exc) from None


def refusals(totals: dict) -> dict[str, dict[str, int]]:
    """Refused messages by kind (pose, cmd, truth) and reason, every reason listed, from
    counters named ``refused_<kind>_<reason>`` (``netmodel.wire.refusal_key``)."""
    return {kind: {r.value: int(totals.get(wire.refusal_key(kind, r), 0)) for r in wire.REFUSALS}
            for kind in wire.KINDS}


def message_fields(totals: dict) -> dict:
    """The summary's message counts, refusals and measured delays, from the robots' counters
    merged (delays None where nothing arrived). ``malformed`` is every pose and command the
    robots refused, whatever the reason; ``refused`` has them (and truths, if the supervisor's
    counts are among ``totals``) by reason. ``law_errors``: the robots' ticks whose law raised
    or returned something unusable, by kind (``agent.laws``)."""
    mean, std = delay_mean_std(totals)
    delays = {"delay_mean_ms": mean, "delay_std_ms": std,
              "delay_p50_ms": delay_percentile(totals, 0.5),
              "delay_p99_ms": delay_percentile(totals, 0.99)}
    refused = refusals(totals)
    return {**{k: int(totals.get(k, 0)) for k in (*COUNTERS, "received", "ticks", "late_ticks")},
            "malformed": sum(refused["pose"].values()) + sum(refused["cmd"].values()),
            "refused": refused,
            "law_errors": {kind: int(totals.get(error_key(kind), 0)) for kind in ERROR_KINDS},
            # the safety filter's (agent.safety): ticks whose velocity it changed, by how much
            "safety": {"interventions": int(totals.get("safety_interventions", 0)),
                       "mean_change": totals.get("safety_change", 0.0) / totals["safety_interventions"]
                       if totals.get("safety_interventions") else 0.0},
            **{k: None if math.isnan(v) else 1e3 * v for k, v in delays.items()}}


def run_summary(kind: str, cfg, H_initial: float, H_final: float, t_converged: float | None,
                t_end: float, final_positions: dict[int, list[float]], **extra) -> dict:
    """The fields of summary.json that ``swarm sim`` and ``swarm run`` share."""
    alpha = cfg.control.effective_alpha
    if "message_bytes" in extra:  # what a law's messages cost, per robot and second of the run
        extra["message_bytes_per_robot_s"] = extra["message_bytes"] / cfg.swarm.n_robots / t_end \
            if t_end > 0 else 0.0
    return {
        "kind": kind,
        "n_robots": cfg.swarm.n_robots,
        "law": cfg.control.law,
        "alpha": str(alpha) if math.isinf(alpha) else alpha,
        "H_initial": H_initial,
        "H_final": H_final,
        "converged": t_converged is not None,
        "t_converged": t_converged,
        "t_end": t_end,
        "final_positions": {str(i): list(map(float, p)) for i, p in sorted(final_positions.items())},
        "alive": sorted(final_positions),
        **extra,
    }


def outcome(summary: dict) -> str:
    """How a run ended, in the words of the last line of ``swarm run`` and ``swarm sim`` (and
    of ``api.Run``'s repr)."""
    state = f"converged at t = {summary['t_converged']:.1f} s" if summary["converged"] else \
        f"not converged by t = {summary['t_end']:.1f} s"
    if summary.get("convergence_note"):
        state += f" ({summary['convergence_note']})"
    errors = {k: n for k, n in summary.get("law_errors", {}).items() if n}
    failed = "; law errors " + ", ".join(f"{k} {n}" for k, n in errors.items()) + \
        " (ticks left out; logs/robot-<id>.log)" if errors else ""
    return f"{state}; H {summary['H_initial']:.6g} -> {summary['H_final']:.6g}{failed}"


def read_metrics(path: Path) -> dict[str, np.ndarray]:
    """metrics.csv as columns of floats (empty cells are NaN)."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return {c: np.array([]) for c in METRICS_COLUMNS}
    return {c: np.array([float(r[c]) if r.get(c) not in ("", None) else math.nan for r in rows])
            for c in rows[0]}


def read_summary(run_dir: Path) -> dict:
    """summary.json of a run directory."""
    return json.loads((Path(run_dir) / "summary.json").read_text())


def read_events(path: Path) -> list[dict]:
    """events.jsonl, possibly while it is written: a last line without its newline is skipped."""
    if not path.exists():
        return []
    text = path.read_text()
    complete = text if text.endswith("\n") else text[: text.rfind("\n") + 1]
    return [json.loads(line) for line in complete.splitlines() if line.strip()]


def _heading_text(h: float | None) -> str:
    return "" if h is None or h != h else repr(float(h))


def read_trajectories(path: Path) -> dict[int, np.ndarray]:
    """trajectories.csv as robot id -> (k, 3) array of (t, x, y)."""
    out: dict[int, list] = defaultdict(list)
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            out[int(row["id"])].append((float(row["t"]), float(row["x"]), float(row["y"])))
    return {i: np.array(v) for i, v in sorted(out.items())}


def last_metrics_row(path: Path) -> dict | None:
    """The last complete row of metrics.csv, reading only its header and its tail."""
    try:
        with open(path, "rb") as fh:
            header = fh.readline().decode().strip().split(",")
            body = fh.tell()
            end = fh.seek(0, os.SEEK_END)
            fh.seek(max(body, end - 4096))
            lines = fh.read().decode(errors="replace").split("\n")
    except FileNotFoundError:
        return None
    # the text after the last newline may be a torn row; csv writes \r\n
    complete = [x.strip() for x in lines[:-1] if x.strip()]
    if not complete:
        return None
    values = complete[-1].split(",")
    if len(values) != len(header):
        return None
    row = dict(zip(header, values))
    return row if row["H_alpha"] else {**row, "H_alpha": "nan"}


FLUSH_TIMEOUT_S = 60.0  # a healthy recording flushes in well under a second
# rerun's batcher gathers what is logged into one chunk per entity and writes it at least this
# often (its default, 0.2 s, cut a 10-robot run into ten chunks a second per entity), or
# sooner once this much is pending. The positions and H_alpha of every sample are kept here
# and sent as columns (one chunk each) as often, or every PENDING_SAMPLES samples. A process
# that dies loses at most the last FLUSH_S seconds of the recording; close() writes the rest.
FLUSH_S = 2.0
FLUSH_BYTES = 16 << 20
# rerun converts and batches each rr.log call: at 100 robots the recording's share of a
# simulated sample (the "recording" row of benchmarks/sim.py's breakdown) was
# 0.6-0.7 ms with an rr.log a sample, 0.3 ms with columns.
PENDING_SAMPLES = 256
# A live view (--view) gets the pending samples this often (FLUSH_S is long to watch), and its
# viewer may take this long to take the end of the stream before the run gives up on it (the
# supervisor's robots wait for their stop meanwhile: well within run.watchdog_s).
VIEW_FLUSH_S = 0.5
VIEW_CLOSE_S = 1.0


class _Both:
    """The file's stream and the live view's as one: each call is made on both."""

    def __init__(self, *streams):
        self._streams = streams

    def set_time(self, *args, **kw) -> None:
        for s in self._streams:
            s.set_time(*args, **kw)

    def log(self, *args, **kw) -> None:
        for s in self._streams:
            s.log(*args, **kw)

    def send_columns(self, *args, **kw) -> None:
        for s in self._streams:
            s.send_columns(*args, **kw)


class Recording:
    """A rerun recording saved to a file: positions and trails, cells, edges used, H_alpha.

    Written in few large chunks (rerun's batcher flushing every :data:`FLUSH_S`; the positions
    and H_alpha of many samples sent as one column each), robots' labels, class ids and radii
    only when the set of robots changes (the viewer keeps a component until it is logged
    again), cells and links as one array each."""

    def __init__(self, path: Path, recording_id: str, trail: int = 600, trail_every_s: float = 1.0,
                 flush_s: float = FLUSH_S, view: str | None = None):
        import rerun as rr  # imported here: a process that records nothing need not load it

        self._rr, self._path = rr, path
        if view is not None:  # the viewer gets the positions this often, not every FLUSH_S
            flush_s = min(flush_s, VIEW_FLUSH_S)
        batcher = rr.ChunkBatcherConfig(flush_tick=flush_s, flush_num_bytes=FLUSH_BYTES)
        self._file = rr.RecordingStream("swarm-emulator", recording_id=recording_id,
                                        batcher_config=batcher)
        self._file.save(str(path))
        self._rec = self._file
        # The live view (supervisor.view): a stream of its own, with every call the file's
        # gets, so a viewer that fails (gone, or silent) never holds up the file's writing,
        # flushing or closing. Asked first: a stream to a port nobody listens on blocks 5 s.
        self.view, self.view_lost = view, None
        self._view = None
        if view is not None:
            self.view_lost = view_mod.unanswered(view)
            if self.view_lost is None:
                self._view = rr.RecordingStream("swarm-emulator", recording_id=recording_id,
                                                batcher_config=batcher)
                self._view.connect_grpc(view)
                self._rec = _Both(self._file, self._view)
        # Every robot's last ``trail`` positions, by id: a ring of float32 points per robot
        # (what the viewer gets), its next slot and how many it holds. A sample writes one
        # point per robot in a few numpy operations, and a trail is gathered, not rebuilt
        # from tuples (10^5 of them a second for 1000 robots).
        self._trail = trail
        self._ring = np.zeros((0, trail, 2), np.float32)
        self._head = np.zeros(0, np.intp)
        self._held = np.zeros(0, np.intp)
        # Re-logging every trail at every sample was half of a reference run's time; the
        # viewer gets the trails at this period and the positions at every sample.
        self._trail_every_s = trail_every_s
        self._next_trail = -math.inf
        self._last: tuple[float, list[int]] | None = None
        self._labelled: list[int] | None = None  # the robots whose labels were logged last
        self._flush_s = flush_s
        # samples not sent yet: times, positions (float32, as the viewer gets them), H_alpha
        self._pending_t: list[float] = []
        self._pending_pts: list[np.ndarray] = []
        self._pending_H: tuple[list[float], list[float]] = ([], [])
        self._pending_since = math.inf  # wall time of the oldest pending sample

    def log_state(self, t: float, positions: dict[int, np.ndarray], cells=None, edges=None,
                  H: float | None = None, points: np.ndarray | None = None) -> None:
        """The state at ``t``. ``cells``: polygons (each (k, 2), closed here), or one array
        (m, k, 2) of closed strips (:func:`cell_strips`); ``edges``: (a, b) id pairs, a list or
        an (m, 2) array, drawn where both robots are in ``positions``; ``points``: the
        positions as one (n, 2) array in increasing id order, if the caller has it."""
        rr, rec = self._rr, self._rec
        rec.set_time("t", duration=t)
        ids = sorted(positions)
        pts = np.array([positions[i] for i in ids]).reshape(-1, 2) if points is None else points
        if ids != self._labelled:  # labels, class ids and radii hold until the robots change
            self._labelled = ids
            # ids as a numpy array: rerun converts a Python list of them ~100x slower
            rec.log("world/robots", rr.Points2D.from_fields(
                radii=0.012, labels=[str(i) for i in ids], class_ids=np.asarray(ids, np.uint16)))
        if not self._pending_t:
            self._pending_since = time.monotonic()
        self._pending_t.append(t)
        self._pending_pts.append(pts.astype(np.float32))
        if H is not None and math.isfinite(H):
            self._pending_H[0].append(t)
            self._pending_H[1].append(H)
        self._remember(ids, pts)
        self._last = (t, ids)
        if t >= self._next_trail:
            self._next_trail = t + self._trail_every_s
            self._log_trails(t, ids)
        if cells is not None:
            if not isinstance(cells, np.ndarray):
                cells = [np.vstack([c, c[:1]]) for c in cells if len(c) >= 3]
            rec.log("world/voronoi", rr.LineStrips2D(cells, radii=0.002, colors=[(120, 120, 120)]))
        if edges is not None:
            # one (k, 2, 2) array: rerun converts a list of small strips 4x slower
            rec.log("world/links", rr.LineStrips2D(_segments(ids, pts, edges), radii=0.0015,
                                                   colors=[(60, 140, 220)]))
        if (len(self._pending_t) >= PENDING_SAMPLES
                or time.monotonic() - self._pending_since >= self._flush_s):
            self._send_pending()

    def _send_pending(self) -> None:
        """The pending samples' positions and H_alpha, as one column each."""
        rr, rec = self._rr, self._rec
        if self._pending_t:
            pts = self._pending_pts
            rec.send_columns("world/robots", indexes=[rr.TimeColumn("t", duration=self._pending_t)],
                             columns=rr.Points2D.columns(positions=np.concatenate(pts))
                             .partition([len(p) for p in pts]))
        t, H = self._pending_H
        if t:
            rec.send_columns("metrics/H_alpha", indexes=[rr.TimeColumn("t", duration=t)],
                             columns=rr.Scalars.columns(scalars=H))
        self._pending_t, self._pending_pts, self._pending_H = [], [], ([], [])

    def _remember(self, ids: list[int], pts: np.ndarray) -> None:
        """Append each robot's position to its trail (at most ``trail`` kept, the oldest
        dropped first, as a deque of that length would)."""
        if not ids:
            return
        if ids[-1] >= len(self._head):  # a robot id beyond the rings: grow them
            size = max(ids[-1] + 1, 2 * len(self._head))
            grow = size - len(self._head)
            self._ring = np.concatenate([self._ring, np.zeros((grow, self._trail, 2), np.float32)])
            self._head = np.concatenate([self._head, np.zeros(grow, np.intp)])
            self._held = np.concatenate([self._held, np.zeros(grow, np.intp)])
        rows = np.asarray(ids, np.intp)
        self._ring[rows, self._head[rows]] = pts
        self._head[rows] = (self._head[rows] + 1) % self._trail
        self._held[rows] = np.minimum(self._held[rows] + 1, self._trail)

    def _log_trails(self, t: float, ids: list[int]) -> None:
        self._rec.set_time("t", duration=t)
        rows = np.asarray(ids, np.intp)
        held = self._held[rows]
        # oldest first: the slots from head - held on, around the ring
        if len(set(held.tolist())) == 1:  # robots sampled together: one (n, k, 2) array,
            k = int(held[0]) if len(held) else 0  # which rerun takes 100x faster than a list
            at = (self._head[rows, None] - k + np.arange(k)) % self._trail
            trails = self._ring[rows[:, None], at]
        else:
            trails = [self._ring[i, (self._head[i] - h + np.arange(h)) % self._trail]
                      for i, h in zip(rows.tolist(), held.tolist())]
        self._rec.log("world/trails", self._rr.LineStrips2D(trails, radii=0.003,
                                                            class_ids=np.asarray(ids, np.uint16)))

    def log_event(self, t: float, text: str) -> None:
        self._rec.set_time("t", duration=t)
        self._rec.log("events", self._rr.TextLog(text))

    def close(self) -> None:
        if self._last is not None:  # the trails up to the last sample, not up to 0.5 s before
            self._log_trails(*self._last)
        try:
            self._send_pending()
            # bounded: after its file writer died (a full disk) rerun's flush can wait forever
            self._file.flush(timeout_sec=FLUSH_TIMEOUT_S)
        except (RuntimeError, TimeoutError) as exc:  # its file writer died: a full disk
            raise WriteError(f"{self._path}: cannot write ({exc}); what was written before "
                             "is kept") from None
        finally:
            self._file.disconnect()
            if self._view is not None:
                self._close_view()

    def _close_view(self) -> None:
        """Hand the viewer the rest of the stream, for at most VIEW_CLOSE_S; a viewer that is
        gone or does not take it is told in ``view_lost`` (the file has it all). A viewer that
        accepts and never answers would hold rerun's disconnect, and the process's exit,
        forever: its connection is shut down first."""
        try:
            self._view.flush(timeout_sec=VIEW_CLOSE_S)
        except (RuntimeError, TimeoutError) as exc:
            self.view_lost = f"the viewer did not take the end of the stream ({exc})"
            view_mod.sever(self.view)
        self._view.disconnect()


def cell_strips(cells) -> np.ndarray:
    """Padded cells (``agent.voronoi.Cells``) as closed strips for the viewer, one (m, k, 2)
    float32 array: each polygon of three or more vertices, then its first vertex repeated up
    to the longest (the same drawing as the polygons closed one by one, which rerun converts
    one strip at a time: 17 ms for 1000 cells)."""
    keep = np.asarray(cells.count) >= 3
    x, y, count = cells.x[keep], cells.y[keep], cells.count[keep]
    slot = np.arange(x.shape[1] + 1)
    at = np.where(slot < count[:, None], slot, 0)
    return np.stack([np.take_along_axis(x, at, 1), np.take_along_axis(y, at, 1)],
                    axis=-1).astype(np.float32)


def _segments(ids: list[int], pts: np.ndarray, edges) -> np.ndarray:
    """Edges (a, b) as segments (m, 2, 2) between the rows of ``pts`` (robots ``ids``), in
    order; edges to a robot not among ``ids`` are left out."""
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    if not len(ids) or not len(edges):
        return np.zeros((0, 2, 2))
    top = max(ids[-1], int(edges.max())) + 1
    row = np.full(top, -1)
    row[ids] = np.arange(len(ids))
    a, b = row[edges[:, 0]], row[edges[:, 1]]
    both = (a >= 0) & (b >= 0)
    return np.stack([pts[a[both]], pts[b[both]]], axis=1)


def report_columns(reports: tuple[str, ...]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The columns a law's figures ``reports`` add to trajectories.csv (``law.NAME``) and to
    metrics.csv (``law.NAME.mean``, ``law.NAME.max`` over the alive robots)."""
    return (tuple(f"law.{r}" for r in reports),
            tuple(f"law.{r}.{agg}" for r in reports for agg in ("mean", "max")))


class RunRecords:
    """metrics.csv, trajectories.csv and recording.rrd of one run, written sample by sample;
    the emulator's supervisor and the reference simulator fill them the same way.
    ``reports``: the figures the law reports (``agent.laws``), each a column of both files;
    ``headings``: the robots are unicycles, and trajectories.csv has their ``heading``;
    ``view``: a live viewer's gRPC URL (``supervisor.view``), streamed what recording.rrd gets."""

    def __init__(self, run_dir: Path, reports: tuple[str, ...] = (), headings: bool = False,
                 view: str | None = None):
        self.reports = reports
        per_robot, aggregated = report_columns(reports)
        self.metrics = CsvLog(run_dir / "metrics.csv", METRICS_COLUMNS + aggregated)
        self.trajectories = CsvLog(run_dir / "trajectories.csv",
                                   TRAJECTORY_COLUMNS + (("heading",) if headings else ()) + per_robot)
        self.headings = headings
        self.final: dict[str, float] = {}  # each figure's mean over the robots at the last sample
        self.recording = Recording(run_dir / "recording.rrd", recording_id=run_dir.name, view=view)
        # robot id -> its last neighbours (as given), their key (a tuple, or an array's bytes)
        # and their listing
        self._listings: dict[int, tuple[list[int] | np.ndarray, tuple[int, ...] | bytes, str]] = {}
        self._id_texts = np.array([], dtype=object)  # str(j) at j, for listings of id arrays

    def _listing(self, i: int, neighbors: list[int] | np.ndarray) -> str:
        """Robot i's neighbours (a list or an array of ids) as the trajectory row writes them;
        a set that did not change since the previous sample (most of them) is not formatted
        again. An array is compared by its bytes (a tuple of 999 ids costs 100 times more),
        unless it is the very read-only array of the previous sample."""
        last = self._listings.get(i)
        if last is not None and last[0] is neighbors and isinstance(neighbors, np.ndarray) \
                and not neighbors.flags.writeable:
            return last[2]  # the same read-only array as last time: the same ids
        array = isinstance(neighbors, np.ndarray)
        key = neighbors.tobytes() if array else tuple(neighbors)
        if last is None or last[1] != key:
            text = self._ids_text(neighbors) if array else " ".join(map(str, key))
            last = neighbors, key, text
        self._listings[i] = neighbors, last[1], last[2]
        return last[2]

    def _ids_text(self, ids: np.ndarray) -> str:
        """An id array's listing from a table of the ids' texts: 6x faster than str() of
        each id, which made a 1000-robot run's first sample (999 ids a row) 0.1 s longer."""
        top = int(ids.max(initial=-1)) + 1
        if top > len(self._id_texts):
            size = max(top, 2 * len(self._id_texts))
            self._id_texts = np.array([str(j) for j in range(size)], dtype=object)
        return " ".join(self._id_texts[ids].tolist())

    def sample(self, t: float, positions: dict[int, np.ndarray], H: float, speed: float,
               neighbors: dict[int, list[int] | np.ndarray], residual: float = math.nan,
               counters: dict | None = None, cells=None, edges=None,
               points: np.ndarray | None = None, reports: dict[int, dict[str, float]] | None = None,
               contacts: dict | None = None, headings: dict[int, float] | None = None) -> None:
        """One row of metrics (message counts and delays from ``counters``, merged over the
        robots), one trajectory row per robot (its neighbours a list or an array of ids), and
        the same state in the recording. ``points``: the positions as one (n, 2) array, in
        increasing id order, when ``positions`` is in that order too (else it is built).
        ``reports``: each robot's latest figures of its law, by name (a robot or a name missing:
        an empty cell); ``contacts``: the least distance between two robots now and the
        collisions so far (``supervisor.contacts``); ``headings``: unicycles' (a column of
        trajectories.csv when the records were made with ``headings``)."""
        counters = counters or {}
        figures, tails = self._figures(positions, reports or {})
        if self.headings:
            headings = headings or {}
            tails = {i: f",{_heading_text(headings.get(i))}{tails.get(i, '')}" for i in positions}
        mean, std = delay_mean_std(counters)
        p50, p99 = (1e3 * d for d in delay_percentiles(counters, (0.5, 0.99)))
        self.metrics.row(t=t, H_alpha=H, n_alive=len(positions), max_speed=speed,
                         max_residual=residual,
                         delay_mean_ms=1e3 * mean, delay_std_ms=1e3 * std,
                         delay_p50_ms=p50, delay_p99_ms=p99,
                         **{k: int(counters.get(k, 0)) for k in COUNTERS}, **figures,
                         **{k: v for k, v in (contacts or {}).items() if not (isinstance(v, float) and math.isinf(v))})
        when = str(_fmt(t))
        # one sample's rows as one text, flushed together; the floats from one tolist()
        xy = (np.array(list(positions.values()), float).reshape(-1, 2) if points is None
              else points).tolist()
        listing = self._listing
        self.trajectories.plain_rows("".join([
            f"{when},{i},{repr(x) if math.isfinite(x) else ''},{repr(y) if math.isfinite(y) else ''},"
            f"{listing(i, neighbors[i])}{tails.get(i, '')}\r\n" for i, (x, y) in zip(positions, xy)]))
        self.trajectories.flush()
        self.recording.log_state(t, positions, cells=cells, edges=edges, H=H, points=points)

    def _figures(self, positions: dict, reports: dict[int, dict[str, float]]) -> tuple[dict, dict[int, str]]:
        """The metrics row's ``law.NAME.mean`` and ``.max`` over the robots in ``positions``,
        and each robot's trajectory cells of its figures (``,v1,v2``); none without figures."""
        if not self.reports:
            return {}, {}
        row, tails = {}, {}
        for name in self.reports:
            values = [reports[i][name] for i in positions if name in reports.get(i, {})]
            if values:
                row[f"law.{name}.mean"] = self.final[name] = sum(values) / len(values)
                row[f"law.{name}.max"] = max(values)
        for i in positions:
            mine = reports.get(i, {})
            tails[i] = "".join("," + (repr(mine[n]) if n in mine else "") for n in self.reports)
        return row, tails

    def view_summary(self) -> dict:
        """summary.json's ``view`` (the live viewer's URL) and ``view_lost`` (why it did not
        get the whole stream, or None), once closed; nothing without a view."""
        rec = self.recording
        return {} if rec.view is None else {"view": rec.view, "view_lost": rec.view_lost}

    def close(self) -> None:
        try:
            self.metrics.close()
            self.trajectories.close()
        finally:  # a full disk stops one writer, not the others' closing
            self.recording.close()
