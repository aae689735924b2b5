"""Reaching a Dask cluster: the client, the workers it has, and a word from the client that its
tasks can hear.

Dask's ``distributed`` is the optional extra ``swarm-emulator[cluster]``: nothing here imports
it until a function needs it (:func:`require` says how to install it when it is missing), so
``swarm sim`` and a sweep on this host never load it.

A running Dask task cannot be told that it was cancelled, nor that its client is gone: Dask
has no public hook for either. So a client that runs long tasks (an emulated sweep cell, a
host of a swarm) repeats a word to them, :class:`Beat`, a Dask ``Variable`` set every
``BEAT_S``; each task listens with :class:`Word`, and ends what it started when the word says
stop or stops coming.
"""

from __future__ import annotations

import os
import re
import threading
import time

from swarm_emulator.experiments.config import ConfigError
from swarm_emulator.experiments.studies.sweep import PROCESSES_PER_CORE

ROBOTS = "robots"  # the worker resource emulated runs take, a process each
CONNECT_TIMEOUT_S = 10  # for the scheduler to answer
BEAT_S = 0.5  # how often a client repeats its word to its tasks
POLL_S = 0.2  # how often a task asks for the word
ADDRESS = re.compile(r"(?:(?:tcp|tls|ws|wss|ucx)://)?(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]+):(\d{1,5})")


class ClusterError(ConfigError):
    """A cluster that cannot be used: a bad address, no extra, no answer; one line."""


def worker_robots(cores: int | None = None) -> int:
    """The ``robots`` resource a worker on a host of ``cores`` cores should advertise."""
    return PROCESSES_PER_CORE * max(1, cores or os.cpu_count() or 1)


# Each function's errors name the option the address came from (``what``): ``--cluster`` on
# the command line, ``cluster`` in the API, ``--swarm-cluster`` or ``SWARM_CLUSTER`` in pytest.


def require(what: str = "--cluster"):
    """Dask's ``distributed``, or a one-line error saying how to install it."""
    try:
        import distributed  # optional dependency: the cluster extra
    except ImportError:
        raise ClusterError(f"{what} needs Dask's distributed, which is not installed: "
                           'pip install "swarm-emulator[cluster]"') from None
    return distributed


def check_address(address: str, what: str = "--cluster") -> str:
    """A scheduler address as Dask takes it (``tcp://10.0.0.5:8786``), or a one-line error."""
    m = ADDRESS.fullmatch(address) if isinstance(address, str) else None
    if m is None or not 0 < int(m.group(2)) < 65536:
        raise ClusterError(f"{what} {address!r}: expected a scheduler address such as tcp://10.0.0.5:8786")
    return address


def connect(address: str, timeout_s: float = CONNECT_TIMEOUT_S, what: str = "--cluster"):
    """A client of the scheduler at ``address`` (``tcp://host:port``); a bad address, a missing
    extra or a scheduler that does not answer within ``timeout_s`` is one line. A ``tls://``
    address is reached with the TLS settings of Dask's configuration (``distributed.comm.tls``)."""
    check_address(address, what)
    distributed = require(what)
    tls = address.startswith("tls://")
    if tls and distributed.Security().get_connection_args("client")["ssl_context"] is None:
        # Dask raises a TypeError deep in its connect, and its half-made client hangs 30 s at exit
        raise ClusterError(f"{what} {address}: a tls:// scheduler needs a client certificate in Dask's "
                           "configuration (distributed.comm.tls.ca-file, client.cert and client.key)")
    try:
        return distributed.Client(address, timeout=timeout_s, set_as_default=False)
    except (OSError, TimeoutError):
        refused = " (or it refused our TLS certificate)" if tls else ""
        raise ClusterError(f"{what} {address}: no Dask scheduler answered within {timeout_s:g} s{refused}") from None


def host_of(address: str) -> str:
    """The host of a Dask address: ``tcp://127.0.0.1:4567`` -> ``127.0.0.1``."""
    return require().comm.get_address_host(address)


def all_workers(client) -> dict:
    """Every worker the scheduler knows, by address (some releases of distributed list five
    unless asked for all)."""
    try:
        return client.scheduler_info(n_workers=-1)["workers"]
    except TypeError:  # an older distributed takes no n_workers: it lists every worker
        return client.scheduler_info()["workers"]


def describe(client) -> str:
    """The cluster as it is now: "2 workers, 4 threads, robots 24-48"."""
    workers = all_workers(client)
    robots = sorted(w.get("resources", {}).get(ROBOTS, 0) for w in workers.values())
    threads = sum(w.get("nthreads", 0) for w in workers.values())
    shown = f", {ROBOTS} {robots[0]:g}-{robots[-1]:g}" if robots and robots[-1] else ""
    return f"{len(workers)} workers, {threads} threads{shown}"


# ---- the client's word to its tasks ---------------------------------------------------------


class Beat:
    """The client's word: one Dask Variable, ``{"beat": N, ...}``, repeated every BEAT_S by a
    thread of the client, N counting up; :meth:`say` changes what else it says."""

    def __init__(self, variable, **state):
        self.variable = variable
        self.state = {"beat": 0, **state}
        self._lock = threading.Lock()
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True, name="swarm cluster beat")

    def say(self, **change) -> None:
        with self._lock:
            self.state.update(change)
            self.variable.set(dict(self.state), timeout=10)

    def start(self) -> None:
        self.say()
        self._thread.start()

    def _loop(self) -> None:
        while not self._done.wait(BEAT_S):
            try:
                self.say(beat=self.state["beat"] + 1)
            except Exception:  # noqa: BLE001 - the main loop notices a scheduler that is gone
                pass

    def close(self) -> None:
        self._done.set()
        if self._thread.ident is not None:
            self._thread.join()
        try:
            self.variable.delete()
        except Exception:  # noqa: BLE001 - best effort: a scheduler that is gone took it along
            pass


class Over(Exception):
    """The client said stop, or fell silent: end what the task started."""


class Word:
    """The client's word as a task hears it (:class:`Beat`): ``check()`` raises :class:`Over`
    when it says ``stop``, or nothing new for ``silence_s``."""

    def __init__(self, variable, silence_s: float):
        self.variable, self.silence_s = variable, silence_s
        self.state: dict = {}
        self.heard = time.monotonic()
        self._asked = -1e9

    def first(self) -> None:
        """The word before anything is started; Over if it said stop, or nothing within
        ``silence_s`` (a task run again after its client ended: the word is deleted then)."""
        try:
            self.state = self.variable.get(timeout=self.silence_s)
        except Exception:  # noqa: BLE001 - as in check()
            raise Over(f"no word from the client within {self.silence_s:g} s") from None
        self.heard = time.monotonic()
        self.check()

    def check(self) -> None:
        now = time.monotonic()
        if now - self._asked >= POLL_S:
            self._asked = now
            try:
                state = self.variable.get(timeout=max(1.0, self.silence_s / 5))
            except Exception:  # noqa: BLE001 - whatever keeps us from hearing the client is silence
                state = self.state
            if state.get("beat") != self.state.get("beat"):
                self.heard = time.monotonic()
            self.state = state
        if self.state.get("stop"):
            raise Over("the client ended the run")
        if time.monotonic() - self.heard > self.silence_s:
            raise Over(f"no word from the client for {self.silence_s:g} s")
