"""What a secured router-to-router link needs in zenoh: which login and which ACL subject let
two secured routers on loopback carry a run's poses both ways (docs/middleware.md).

    python benchmarks/probe_mesh_auth.py

Router A listens on tcp/ (clients) and tls/ (routers) with the run's password file, ACL and
certificates (mutual TLS); router B has the same and dials A's tls/ endpoint. A client of each
puts its own pose for 4 s; the probe prints whether B got linked to A within 5 s and how many
poses crossed each way, for: the ACL without a rule for the link, or with a rule for all the
run's keys whose subject is the user ``router``, the certificate's common name (with and
without ``link_protocols = ["tls"]``), or both; B logging in as ``router`` or not; B holding a
certificate of another CA. Each case runs in a fresh process.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import zenoh

from swarm_emulator.netmodel import security, session

RUN = "probe"
CASES = [("none", "login", "same"), ("user", "login", "same"), ("cn", "login", "same"),
         ("both", "login", "same"), ("cn-tls", "login", "same"), ("cn-tls", "nologin", "same"),
         ("cn-tls", "login", "otherca")]


def probe(subject: str, login: str, ca: str) -> dict:
    tmp = Path(tempfile.mkdtemp())
    d = tmp / "run"
    security.write_run_secrets(d, RUN, 2)
    acl = security.acl(RUN, 2)
    # take out the project's own rule for the link, then put the probed one in
    acl["policies"] = [p for p in acl["policies"] if p["subjects"] != ["routers"]]
    acl["subjects"] = [s for s in acl["subjects"] if s["id"] != "routers"]
    if subject != "none":
        who = {"id": "probed"}
        if subject in ("user", "both"):
            who["usernames"] = [security.ROUTER]
        if subject in ("cn", "both", "cn-tls"):
            who["cert_common_names"] = [security.ROUTER_CN]
        if subject == "cn-tls":
            who["link_protocols"] = ["tls"]
        acl["subjects"].append(who)
        acl["policies"].append({"rules": ["routers-relay"], "subjects": ["probed"]})
    tls_a = security.read_tls_files(d)
    if ca == "otherca":
        security.write_run_secrets(tmp / "other", RUN, 2)
    tls_b = security.read_tls_files(tmp / "other") if ca == "otherca" else tls_a
    pa, pb, pt = session.free_port(), session.free_port(), session.free_port()
    a = zenoh.open(session.config("router", listen=[f"tcp/127.0.0.1:{pa}", f"tls/127.0.0.1:{pt}"],
                                  passwords_file=d / "passwords", access_control=acl, tls=tls_a))
    auth = security.read_credentials(security.cred_path(d, security.ROUTER)) if login == "login" else None
    b = zenoh.open(session.config("router", listen=[f"tcp/127.0.0.1:{pb}"], connect=[f"tls/127.0.0.1:{pt}"],
                                  passwords_file=d / "passwords", access_control=acl, tls=tls_b, auth=auth))
    t0 = time.monotonic()
    while not list(b.info.routers_zid()) and time.monotonic() - t0 < 5:
        time.sleep(0.01)
    linked = bool(list(b.info.routers_zid()))
    cred = lambda u: security.read_credentials(security.cred_path(d, u))
    c0 = zenoh.open(session.config("client", connect=[f"tcp/127.0.0.1:{pa}"], auth=cred("robot-0")))
    c1 = zenoh.open(session.config("client", connect=[f"tcp/127.0.0.1:{pb}"], auth=cred("robot-1")))
    keys, got = session.Keys(RUN), {"A to B": 0, "B to A": 0}

    def count(way, key):
        return lambda s: got.__setitem__(way, got[way] + 1) if str(s.key_expr) == key else None

    subs = [c1.declare_subscriber(keys.pose_all, count("A to B", keys.pose(0))),
            c0.declare_subscriber(keys.pose_all, count("B to A", keys.pose(1)))]
    t0 = time.monotonic()
    while time.monotonic() - t0 < 4:
        c0.put(keys.pose(0), b"x")
        c1.put(keys.pose(1), b"x")
        time.sleep(0.05)
    for s in subs:
        s.undeclare()
    for z in (c0, c1, b, a):
        z.close()
    return {"subject": subject, "B logs in": login, "B's CA": ca, "linked": linked, **got}


def main() -> None:
    if len(sys.argv) == 4:
        print(json.dumps(probe(*sys.argv[1:])), flush=True)
        return
    for case in CASES:
        out = subprocess.run([sys.executable, __file__, *case], capture_output=True, text=True, timeout=120)
        print(out.stdout.strip() or f"{case}: failed: {out.stderr.strip().splitlines()[-1:]}")


if __name__ == "__main__":
    main()
