"""``swarm run --cluster ADDRESS``: one swarm spread over the workers of a Dask cluster, as over hosts.

Where each process runs
    This process, the client, keeps the supervisor, the run directory and a router of its own,
    the hub, which listens on the address this host reaches the first worker from. On every
    worker taking part, one long-running Dask task (:func:`host`) starts, each in its own
    session (so it ends by its process group): a router listening on the worker's own address
    and meshed with the hub, a relay when the run's transport is the relay, and the worker's
    share of the robots, forked by a fork server of its own (``run.robot_start = "spawn"``: each
    spawned), every robot a client of its worker's router. The mesh is a star around the hub,
    as ``--routers K`` meshes K routers with the first: the supervisor is a client of the hub,
    so a worker that is lost costs it that worker's robots, never its own router.

Which robot runs where
    The workers sorted by address (at most ``swarm.n_robots`` of them take part); robot ``i``
    runs on worker ``i % W``. It is the rule ``--routers K`` uses for its routers, so relay k
    (``--share k/W``, on worker k) serves exactly the robots of worker k. ``pids.json`` names
    every remote process with ``{"host", "worker", "pid"}`` (the local ones by pid alone, as
    ``swarm run`` does), and ``summary.json`` has a ``cluster`` section: the rule, each worker's
    robots, router, and log directory, each robot's host, worker and pid, and the workers lost.

Start-up
    The hub first; then the host tasks (their routers, relays, fork servers) and the supervisor
    start together; each host reports its processes on a Dask ``Queue`` and waits for the word
    "go", which the client gives once the supervisor listens and every host is up (robots that
    start before the supervisor only take the CPU from it, as in ``swarm run``).

Teardown is total
    The client's word to its hosts is one Dask ``Variable``, ``{"beat", "go", "stop"}``, set
    again every ``BEAT_S`` by a thread of the client. The run ending, failing, or being
    interrupted (Ctrl-C, SIGTERM) sets ``stop``: each host task ends its processes (robots,
    relay and fork server, its router last), sends back their logs and returns; the client
    ends its supervisor meanwhile, waits for the hosts (``TEARDOWN_S`` at most, then a line
    names a worker that did not confirm), and ends its hub last. If the client dies, or the scheduler,
    the beat stops and every host task ends its processes ``run.watchdog_s`` later; if a worker
    dies, its router sees its stdin pipe close and its fork server likewise, which ends its
    robots; the robots' and relays' own watchdogs (the supervisor's heartbeat) remain the last
    resort.

A worker lost mid-run
    The scheduler drops it at once, and the hub the tokens of its robots, which the supervisor
    records as ``robot_lost`` as for any robot that died unasked; the run goes on with the
    others, the client says so in one line, and ``summary.json``'s ``cluster.lost_workers``
    names the worker, when it was noticed and its robots. A worker lost before the robots were
    started fails the run in one line naming it. Its task is cancelled, so it never runs again.

Secured (``--secure``)
    The client writes the run's secrets into ``RUN_DIR/secrets`` as ``swarm run --secure`` does
    (a relay user per worker; the routers' certificate names the address the workers reach this
    host at), its hub admits only the run's users and listens on a ``tls/`` endpoint, and each
    worker's router dials that over mutual TLS, logging in as ``router``. Each host task gets,
    inside the task, so over Dask's own connection, only what its processes need
    (``security.host_secrets``): its router's files, their password file holding only its own
    robots' and relay's lines, and those processes' ``.cred`` files; never the supervisor's
    password nor another worker's robots'. It writes them into ``swarm-run-<run id>/secrets``
    (mode 0700, files 0600) and removes them once its processes have ended (a worker killed
    outright leaves them there). How private Dask's connection is is Dask's to say:
    docs/guide/07-security.md.

Logs
    Each host keeps its processes' logs in ``<worker's local directory>/swarm-run-<run id>/logs``
    and returns them (the last ``LOG_TAIL_BYTES`` of each) at the end, into the run directory's
    ``logs/``; a lost worker's stay where it kept them (``cluster.workers[].logs``). A remote
    process that fails is reported with its log's last line as it happens.

Every worker needs swarm-emulator installed, and the scenario's own files and modules (a
density raster, a user's law) at the same paths.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from swarm_emulator.experiments import config as config_mod
from swarm_emulator.experiments.cluster.connection import (POLL_S, Beat, Over, Word, all_workers, connect,
                                                           host_of, require)
from swarm_emulator.experiments.run import forkserver, runner
from swarm_emulator.experiments.run.children import (FORK_SERVER, Child, RunError, check_children, id_list,
                                                     stop_all, stop_run, wait_for_line, why)
from swarm_emulator.netmodel import security
from swarm_emulator.supervisor.records import read_events, read_summary, write_json
from swarm_emulator.supervisor.supervisor import UP_LINE

PLACEMENT = "robot i on worker i % W, the W workers sorted by address"
PUMP_S = 0.1  # how often the client reads the hosts' reports
MEMBERS_S = 0.5  # how often the client asks the scheduler which workers are still there
# how long the client waits for its hosts to end their processes: children.stop_run's rounds of
# SIGTERM, 5 s of grace and SIGKILL (robots and relay, fork server, router) at their slowest
TEARDOWN_S = 30.0
LOG_TAIL_BYTES = 1 << 20


@dataclass(frozen=True)
class Share:
    """One worker's part of the run."""
    worker: str  # its Dask address
    index: int  # k: its relay serves the robots with id % of == k
    of: int
    robots: tuple[int, ...]


def assign(workers, n_robots: int) -> list[Share]:
    """Robot i on worker i % W, the workers sorted by address, at most ``n_robots`` of them."""
    chosen = sorted(workers)[:n_robots]
    return [Share(w, k, len(chosen), tuple(range(k, n_robots, len(chosen)))) for k, w in enumerate(chosen)]


@dataclass(frozen=True)
class HostJob:
    """What a host task is told (pickled to its worker)."""
    share: Share
    run_id: str
    config_toml: str  # the run's resolved config.toml
    hub: str  # the client's router, which the host's router meshes with (its tls/ endpoint if secured)
    relay: bool
    robot_start: str
    start_window: int
    word: str  # the Dask Variable of the client's word ({"beat", "go", "stop"})
    reports: str  # the Dask Queue the host reports on
    silence_s: float  # the client silent this long: the host ends its processes
    startup_timeout_s: float  # how long the host waits for "go"
    # secured: this host's files of the run's secrets (security.host_secrets); never in a repr,
    # which Dask logs with a failed task's arguments
    secrets: dict[str, str] | None = field(default=None, repr=False)


# ---- the worker's side ---------------------------------------------------------------------


class _Reports:
    """A host's reports to the client: its processes as they start, and how each ended."""

    def __init__(self, queue, k: int):
        self.queue, self.k = queue, k
        self.told: set[str] = set()

    def put(self, kind: str, **fields) -> None:
        try:
            self.queue.put({"k": self.k, "kind": kind, **fields}, timeout=5)
        except Exception:  # noqa: BLE001 - the client or scheduler gone: Word.check ends us
            pass

    def exits(self, children: list[Child]) -> None:
        for c in children:
            if c.name not in self.told and (rc := c.proc.poll()) is not None:
                self.told.add(c.name)
                self.put("exit", name=c.name, rc=rc, last=forkserver.last_line(c.log))


def _pids(children: list[Child]) -> dict[str, int]:
    return {c.name: c.proc.pid for c in children}


def host(job: HostJob) -> dict:
    """The Dask task of one worker: start its router, relay and robots, report them, and end
    them when the client says stop or falls silent. Returns where its logs are and their
    tails, by file name."""
    distributed = require()
    worker = distributed.get_worker()
    home = Path(worker.local_directory) / f"swarm-run-{job.run_id}"
    logs = home / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    conf = home / "config.toml"
    conf.write_text(job.config_toml)
    k = job.share.index
    word = Word(distributed.Variable(job.word), job.silence_s)
    reports = _Reports(distributed.Queue(job.reports), k)
    children: list[Child] = []
    server: forkserver.ForkServer | None = None
    secret_dir = None if job.secrets is None else home / "secrets"
    try:
        word.first()
        if secret_dir is not None:
            security.write_secrets(secret_dir, job.secrets)
        if job.robot_start == "fork":  # its imports overlap the router's start
            server = forkserver.ForkServer(logs / f"fork-server-w{k}.log")
            children.append(Child(f"{FORK_SERVER} w{k}", server.proc, server.log))
        router = runner.start_local_router(home, mesh=(job.hub,), name=f"router w{k}",
                                           host=host_of(worker.address), secure_dir=secret_dir)
        children.append(router)
        if job.relay:
            children.append(runner.start_relay(k, job.share.of, job.run_id, router.endpoint, conf, logs,
                                               runner.login(secret_dir, security.relay_user(k))))
        if server is not None:
            server.wait_up()
        reports.put("up", router=router.endpoint, logs=str(logs), pids=_pids(children))

        def check() -> None:
            word.check()
            reports.exits(children)

        deadline = time.monotonic() + job.startup_timeout_s
        word.check()
        while not word.state.get("go"):
            if time.monotonic() > deadline:
                raise RunError(f"no word to start the robots within {job.startup_timeout_s:g} s")
            reports.exits(children)
            time.sleep(POLL_S / 4)
            word.check()

        def agent(i: int) -> tuple[list[str], Path]:
            return (["agent", "--id", str(i), "--run", job.run_id, "--connect", router.endpoint,
                     "--config", str(conf), *runner.login(secret_dir, security.robot_user(i)),
                     *(["--relay"] if job.relay else [])], logs / f"robot-{i}.log")

        def started(new: list[Child]) -> None:
            children.extend(new)
            reports.put("started", pids=_pids(new))

        runner.start_robots(job.share.robots, agent, server, job.start_window, check, started)
        while True:
            check()
            time.sleep(POLL_S)
    except Over:
        pass
    except (RunError, forkserver.ForkServerError, security.SecurityError, OSError) as exc:
        reports.put("failed", why=str(exc))
    finally:
        stop_run(children, server)
        reports.exits(children)
        if secret_dir is not None:  # the logs stay (a lost worker's are read there); the secrets go
            shutil.rmtree(secret_dir, ignore_errors=True)
    return {"logs": str(logs), "tails": _tails(logs)}


def _tails(logs: Path) -> dict[str, bytes]:
    out = {}
    for path in sorted(logs.glob("*.log")):
        try:
            with open(path, "rb") as fh:
                fh.seek(max(0, path.stat().st_size - LOG_TAIL_BYTES))
                out[path.name] = fh.read()
        except OSError:
            pass  # best effort: the rest still comes back
    return out


# ---- the client's side ---------------------------------------------------------------------


class Remote:
    """A ``Popen``-like handle of a process on a worker: its pid there and, once its host
    reports it, its exit status. It is never signalled from here: its host task ends it."""

    stdin = None

    def __init__(self, hosts: "Hosts", pid: int):
        self.hosts, self.pid = hosts, pid
        self.returncode: int | None = None

    def poll(self) -> int | None:
        self.hosts.pump()
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout)
            time.sleep(PUMP_S / 2)
        return self.returncode


class Hosts:
    """The client's view of its host tasks: the processes they report (as :class:`Child`
    handles on ``children`` and ``robots``, the lists ``runner.watch`` follows), their exits,
    the workers lost."""

    def __init__(self, client, address: str, shares: list[Share], run_dir: Path, queue):
        self.client, self.address, self.shares, self.run_dir, self.queue = client, address, shares, run_dir, queue
        self.children: list[Child] = []  # the local ones and the remote ones reported so far
        self.robots: list[Child] = []
        self.up: dict[int, dict] = {}  # host k -> its "up" report
        self.by_name: dict[str, Child] = {}  # every remote process reported, a lost worker's too
        self.failed: str | None = None
        self.lost: list[dict] = []
        self.futures: list = []
        self.results: dict[int, dict] = {}
        self._pumped = self._asked = -1e9

    def pump(self) -> None:
        """Take in the hosts' reports (at most every PUMP_S)."""
        if time.monotonic() - self._pumped < PUMP_S:
            return
        self._pumped = time.monotonic()
        try:
            items = self.queue.get(batch=True)
        except Exception as exc:  # noqa: BLE001 - a scheduler gone, in whatever way
            self.failed = f"lost the Dask scheduler at {self.address} ({type(exc).__name__}: {exc})"
            return
        for m in items:
            self._take(m)

    def _take(self, m: dict) -> None:
        share = self.shares[m["k"]]
        if any(lost["worker"] == share.worker for lost in self.lost):
            return
        if m["kind"] in ("up", "started"):
            for name, pid in m["pids"].items():
                child = Child(name, Remote(self, pid), self.run_dir / "logs" / f"{name.replace(' ', '-')}.log",
                              worker=share.worker)
                self.by_name[name] = child
                self.children.append(child)
                if name.startswith("robot"):
                    self.robots.append(child)
            if m["kind"] == "up":
                self.up[m["k"]] = m
            self.record()
        elif m["kind"] == "exit" and (child := self.by_name.get(m["name"])) is not None:
            if m["rc"] != 0 and m["last"] and not child.log.exists():
                # what it said last, for the runner's one-line reason; the whole log comes at the end
                child.log.write_text(m["last"] + "\n")
            child.proc.returncode = m["rc"]
        elif m["kind"] == "failed":
            self.failed = f"worker {share.worker}: {m['why']}"

    def check(self) -> None:
        """Raise RunError for a host that failed or a scheduler gone; a worker that left is
        lost (before the robots were started: RunError naming it)."""
        self.pump()
        if self.failed:
            raise RunError(self.failed)
        for share, f in zip(self.shares, self.futures):
            if f.status == "error":  # e.g. swarm-emulator missing on that worker
                exc = f.exception()
                raise RunError(f"worker {share.worker}: its host task failed ({type(exc).__name__}: {exc})")
            if f.status == "finished":  # it ends only when told to, or when it heard nothing from here
                raise RunError(f"worker {share.worker}: its host task ended its processes before the run "
                               f"did (it heard nothing from here for run.watchdog_s)")
        if time.monotonic() - self._asked < MEMBERS_S:
            return
        self._asked = time.monotonic()
        for share in self._gone():
            self._lose(share)

    def _gone(self) -> list[Share]:
        """The workers that left the cluster and are not counted lost yet; RunError if the
        scheduler cannot say."""
        try:
            present = set(all_workers(self.client))
        except Exception as exc:  # noqa: BLE001
            raise RunError(f"lost the Dask scheduler at {self.address} ({type(exc).__name__}: {exc})") from None
        lost = {x["worker"] for x in self.lost}
        return [s for s in self.shares if s.worker not in present and s.worker not in lost]

    def _lose(self, share: Share, ending: bool = False) -> None:
        """Count ``share``'s worker lost, its robots with it; before the robots were started
        that fails the run (RunError naming it), unless the run is ``ending`` anyway."""
        events = read_events(self.run_dir / "events.jsonl")
        start = next((e for e in events if e["event"] == "run_start"), None)
        if start is None and not ending:
            raise RunError(f"worker {share.worker} (host {host_of(share.worker)}) left the Dask cluster "
                           f"before the robots were started (robots {id_list(list(share.robots))})")
        t = None if start is None else round(time.time() - start["t0_unix"], 3)
        self.lost.append({"worker": share.worker, "t": t, "robots": list(share.robots)})
        if self.futures:
            self.client.cancel([self.futures[share.index]])  # never to run again
        gone = {id(c) for c in self.children if c.worker == share.worker}
        self.children[:] = [c for c in self.children if id(c) not in gone]
        self.robots[:] = [c for c in self.robots if id(c) not in gone]
        when = "" if t is None else f" at t = {t:.1f} s"
        print(f"swarm run: worker {share.worker} left the Dask cluster{when}; its robots "
              f"{id_list(list(share.robots))} are lost with it", file=sys.stderr)

    def all_up(self) -> bool:
        return len(self.up) == len(self.shares)

    def record(self) -> None:
        """pids.json: the local processes by pid, every remote one reported (a lost worker's
        too: they may outlive it) by host, worker and pid."""
        local = {c.name: c.proc.pid for c in self.children if c.worker is None}
        remote = {c.name: {"host": host_of(c.worker), "worker": c.worker, "pid": c.proc.pid}
                  for c in self.by_name.values()}
        write_json(self.run_dir / "pids.json", {"runner": os.getpid(), **local, **remote})

    def collect(self, timeout: float) -> None:
        """Wait for the hosts to end their processes; their logs into the run directory's logs/."""
        deadline = time.monotonic() + timeout
        # a lost worker's task never ends: it waits for a worker that is gone
        pending = {k: f for k, f in enumerate(self.futures) if not f.cancelled()}
        why = f"not within {timeout:g} s"
        while pending and time.monotonic() < deadline:
            for k, f in list(pending.items()):
                if f.done():
                    del pending[k]
                    try:
                        self.results[k] = f.result()
                    except Exception as exc:  # noqa: BLE001 - named, and the others still come back
                        print(f"swarm run: worker {self.shares[k].worker}: its host task failed "
                              f"({type(exc).__name__}: {exc})", file=sys.stderr)
            if time.monotonic() - self._asked >= MEMBERS_S:  # the scheduler, as check() asks it
                self._asked = time.monotonic()
                try:
                    gone = self._gone()  # lost while the run ended, or just before it noticed
                except RunError as exc:
                    why = str(exc)
                    break
                for share in gone:
                    self._lose(share, ending=True)
                    pending.pop(share.index, None)
            time.sleep(PUMP_S)
        for k in pending:
            print(f"swarm run: worker {self.shares[k].worker} did not report its processes ended ({why}); "
                  "it ends them once it hears nothing from here", file=sys.stderr)
        for result in self.results.values():
            for name, data in result["tails"].items():
                try:
                    (self.run_dir / "logs" / name).write_bytes(data)
                except OSError as exc:
                    print(f"swarm run: cannot copy log {name} ({exc}); it is in {result['logs']}",
                          file=sys.stderr)
        try:
            self.client.cancel(self.futures)
        except Exception:  # noqa: BLE001 - a scheduler gone forgot them anyway
            pass

    def describe(self) -> dict:
        """summary.json's ``cluster`` section."""
        lost = {x["worker"] for x in self.lost}
        robots = {c.name.split()[1]: {"host": host_of(c.worker), "worker": c.worker, "pid": c.proc.pid}
                  for c in self.by_name.values() if c.name.startswith("robot")}
        return {
            "scheduler": self.address,
            "placement": PLACEMENT,
            "workers": [{"worker": s.worker, "host": host_of(s.worker), "robots": list(s.robots),
                         "router": self.up.get(s.index, {}).get("router"),
                         "logs": self.up.get(s.index, {}).get("logs"), "lost": s.worker in lost}
                        for s in self.shares],
            "robots": dict(sorted(robots.items(), key=lambda kv: int(kv[0]))),
            "lost_workers": self.lost,
        }


def run(cfg: config_mod.Config, run_dir: Path, cluster, progress: runner.Progress | None = None,
        run_id: str | None = None, stop: threading.Event | None = None, relay: bool | None = None,
        view: str | None = None, injected: Mapping[int, str] | None = None,
        hub: Callable[[str], None] | None = None, secure: bool = False) -> dict:
    """Run the scenario over the workers of a Dask cluster (see the module docstring): ``cluster``
    is the scheduler's address, connected to here and closed after, or a ``distributed.Client``,
    left open. Returns summary.json's content, with its ``cluster`` section. Raises RunError and
    KeyboardInterrupt as ``runner.run`` does; in every case every process of the run, here and
    on the workers, is ended (or told to end) before it returns or raises. ``view``: a live
    viewer's gRPC URL, streamed by the supervisor (which runs here); ``injected``: as
    ``runner.run``'s; ``hub``: called with the endpoint of the router here once it listens (the
    pytest plugin's handle puts its commands there); ``secure``: as ``runner.run``'s, each
    worker sent only its own part of the secrets (the module docstring)."""
    distributed = require()
    cfg, relay, run_dir, run_id = runner.prepare(cfg, run_dir, run_id, relay)
    started, launched_at = time.monotonic(), time.time()
    own = isinstance(cluster, str)
    client = connect(cluster, cfg.run.connect_timeout_s) if own else cluster
    address = client.scheduler.address
    try:
        shares = assign(all_workers(client), cfg.swarm.n_robots)
        if not shares:
            raise RunError(f"the Dask cluster at {address} has no workers")
        if ipv6 := [s.worker for s in shares if ":" in host_of(s.worker)]:
            # our routers' endpoints and free ports are IPv4's (netmodel.session.free_port)
            raise RunError(f"workers {', '.join(ipv6)}: IPv6 addresses are not supported yet")
        _run(distributed, client, address, shares, cfg, run_dir, run_id, relay, started, launched_at,
             progress, stop, view, injected, hub, secure)
        return read_summary(run_dir)
    finally:
        if own:
            client.close()


def _run(distributed, client, address: str, shares: list[Share], cfg: config_mod.Config, run_dir: Path,
         run_id: str, relay: bool, started: float, launched_at: float, progress, stop,
         view: str | None, injected: Mapping[int, str] | None, on_hub: Callable[[str], None] | None,
         secure: bool) -> None:
    names = f"swarm-run-{run_id}"
    beat = Beat(distributed.Variable(f"{names}-word", client=client), go=False)
    queue = distributed.Queue(f"{names}-reports", client=client)
    hosts = Hosts(client, address, shares, run_dir, queue)
    try:
        # the hub listens where this host reaches the workers from (loopback for a local cluster)
        here = distributed.utils.get_ip(host_of(shares[0].worker))
        secret_dir = run_dir / "secrets" if secure else None
        if secret_dir is not None:  # a relay per worker; the workers' routers dial the hub by its address
            security.write_run_secrets(secret_dir, run_id, cfg.swarm.n_robots, relays=len(shares), tls_hosts=[here])
        hub = runner.start_local_router(run_dir, host=here, secure_dir=secret_dir, mesh_listen=secure)
        hosts.children.append(hub)
        hosts.record()
        if on_hub is not None:
            on_hub(hub.endpoint)
        beat.start()
        job = HostJob(shares[0], run_id, (run_dir / "config.toml").read_text(), hub.mesh_endpoint or hub.endpoint,
                      relay, cfg.run.robot_start, cfg.run.start_window, f"{names}-word", f"{names}-reports",
                      cfg.run.watchdog_s, cfg.run.startup_timeout_s)

        def job_of(s: Share) -> HostJob:
            users = [security.robot_user(i) for i in s.robots] + ([security.relay_user(s.index)] if relay else [])
            return dataclasses.replace(job, share=s, secrets=None if secret_dir is None else
                                       security.host_secrets(secret_dir, users))

        hosts.futures = [client.submit(host, job_of(s), key=f"{names}-host-{s.index}", workers=[s.worker],
                                       allow_other_workers=False, pure=False, retries=0)
                         for s in shares]
        supervisor = runner.start_supervisor(run_dir, run_id, hub.endpoint, launched_at,
                                             runner.login(secret_dir, security.SUPERVISOR), view=view)
        hosts.children.append(supervisor)
        hosts.record()

        def check() -> None:
            if stop is not None and stop.is_set():
                raise KeyboardInterrupt
            hosts.check()
            check_children(hosts.children, run_dir, injected)
            if supervisor.proc.poll() is not None:
                raise RunError(f"supervisor exited with status {supervisor.proc.returncode} before the "
                               f"robots started: {why(supervisor.log)}")

        timeout = cfg.run.connect_timeout_s + 30.0
        if not wait_for_line(supervisor.log, UP_LINE.encode(), timeout, check):
            raise RunError(f"supervisor did not come up within {timeout:g} s: {why(supervisor.log)}")
        deadline = time.monotonic() + cfg.run.startup_timeout_s
        while not hosts.all_up():
            check()
            if time.monotonic() > deadline:
                missing = [s.worker for s in shares if s.index not in hosts.up]
                raise RunError(f"workers {', '.join(missing)} did not start their routers within "
                               f"run.startup_timeout_s = {cfg.run.startup_timeout_s:g} s (busy with other tasks?)")
            time.sleep(PUMP_S / 2)
        beat.say(go=True)
        runner.watch(cfg, supervisor, hosts.children, hosts.robots, run_dir, started, stop, progress, injected,
                     check=hosts.check)
    finally:
        _teardown(beat, hosts, run_dir)


def _teardown(beat: Beat, hosts: Hosts, run_dir: Path) -> None:
    """Tell the hosts to stop and end the supervisor meanwhile; wait for the hosts (their
    processes can still say goodbye through the hub), then end the hub; the records last."""
    try:
        beat.say(stop=True)
    except Exception:  # noqa: BLE001 - the hosts end by the silence rule instead
        pass
    stop_all([c for c in hosts.children if c.name == "supervisor"])
    if hosts.futures:
        hosts.collect(TEARDOWN_S)
    beat.close()
    try:
        hosts.queue.close()
    except Exception:  # noqa: BLE001 - a scheduler gone took it along
        pass
    stop_run(hosts.children, None)  # the local ones: the hosts end theirs
    hosts.record()
    if (run_dir / "summary.json").exists():
        summary = read_summary(run_dir)
        summary["cluster"] = hosts.describe()
        write_json(run_dir / "summary.json", summary)
