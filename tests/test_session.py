"""Settings every process's zenoh session gets from netmodel.session."""

import os
import subprocess
import sys

import pytest

from swarm_emulator.netmodel import session

PROBE = """
import os, zenoh
from swarm_emulator.netmodel import session
z = zenoh.open(session.config("peer"))
print(os.environ["ZENOH_RUNTIME"], len(os.listdir("/proc/self/task")))
z.close()
"""


def probe(runtime: str | None) -> tuple[str, int]:
    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    if runtime is not None:
        env["ZENOH_RUNTIME"] = runtime
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True,
                         check=True, timeout=60).stdout.split()
    return " ".join(out[:-1]), int(out[-1])


def test_zenoh_runs_in_one_worker_thread_unless_the_user_says_otherwise():
    ours, threads = probe(None)
    theirs, default_threads = probe("()")  # zenoh's own defaults
    assert ours == session.RUNTIME and theirs == "()"
    assert threads < default_threads  # the tasks really share one thread


def test_digits_that_int_cannot_read_are_not_ids_or_ports():
    # "²" and "³" are digits to str.isdigit() and not to int(): a key, an endpoint or a robot's
    # counter that ends in them is not an id, a port or a histogram bin, and nothing raises
    from swarm_emulator.netmodel.link import delay_percentiles

    assert session.key_id("swarm/r/truth/²") is None and session.key_id("swarm/r/truth/12") == 12
    with pytest.raises(ValueError, match="PROTO/HOST:PORT"):
        session.check_endpoint("tcp/127.0.0.1:7²")
    assert delay_percentiles({"dh²": 5, "dh³³": 1, "dh3": 1}, (0.5,)) == delay_percentiles({"dh3": 1}, (0.5,))
