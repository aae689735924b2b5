"""Only a run's own processes may speak: credentials, the ACL, and a secured run.

The ACL's rules are checked twice: against a model of zenoh's decision (allow when a rule's key
expression includes the message's; zenoh's ``policy_decision_point``) for every key a process
uses, and through a real router process on loopback, where forged messages must never reach a
subscriber. Waits are on events (a message arriving, a process exiting), never fixed sleeps.
"""

import json
import os
import signal
import stat
import subprocess
import time

import pytest
import zenoh
from cryptography import x509

from swarm_emulator.experiments import config as C
from swarm_emulator.experiments.run import children, runner
from swarm_emulator.netmodel import security, session
from swarm_emulator.supervisor.records import read_events, read_summary
from helpers import drain, login, run_across_two_routers, swarm_cli, until

RUN = "sec"
pytestmark = pytest.mark.usefixtures("no_process_left_behind")




def allowed(acl: dict, user: str, flow: str, message: str, key: str) -> bool:
    """zenoh's decision with default_permission = deny and allow rules only: some rule of a
    policy naming ``user`` covers the flow and message and has a key expression including ``key``."""
    assert acl["default_permission"] == "deny"
    subjects = {s["id"] for s in acl["subjects"] if user in s.get("usernames", [])}
    rule_ids = {r for p in acl["policies"] if subjects & set(p["subjects"]) for r in p["rules"]}
    return any(r["id"] in rule_ids and flow in r["flows"] and message in r["messages"]
               and any(zenoh.KeyExpr(k).includes(zenoh.KeyExpr(key)) for k in r["key_exprs"])
               for r in acl["rules"])


def test_each_process_may_use_exactly_its_own_keys():
    n, keys = 3, session.Keys(RUN)
    acl = security.acl(RUN, n)
    sup, r0, r1 = security.SUPERVISOR, security.robot_user(0), security.robot_user(1)
    rl = security.relay_user(0)
    # everything the robots and the supervisor do (agent/robot.py, supervisor/supervisor.py)
    for user, flow, message, key in [
            (r0, "ingress", "put", keys.pose(0)), (r0, "ingress", "put", keys.truth(0)),
            (r0, "ingress", "liveliness_token", keys.robot_alive(0)),
            (r0, "ingress", "declare_subscriber", keys.pose_all),
            (r0, "ingress", "declare_subscriber", keys.cmd(0)),
            (r0, "ingress", "declare_subscriber", keys.cmd_all),
            (r0, "egress", "put", keys.pose(1)), (r0, "egress", "put", keys.cmd(0)),
            (r0, "egress", "put", keys.cmd_all),
            (sup, "ingress", "put", keys.cmd_all), (sup, "ingress", "put", keys.cmd(2)),
            (sup, "ingress", "liveliness_token", keys.supervisor_alive),
            (sup, "ingress", "declare_subscriber", keys.truth_all),
            (sup, "ingress", "declare_liveliness_subscriber", keys.robot_alive_all),
            (sup, "egress", "put", keys.truth(1)),
            (sup, "egress", "liveliness_token", keys.robot_alive(2)),
            # the relay (netmodel/relay.py) and what robots and supervisor do with it
            (rl, "ingress", "declare_subscriber", keys.pose_all),
            (rl, "ingress", "declare_subscriber", keys.cmd_all),
            (rl, "egress", "put", keys.pose(2, (3, 1))), (rl, "egress", "put", keys.cmd_all),
            (rl, "ingress", "put", keys.relayed(0)), (rl, "ingress", "put", keys.relayed(2)),
            (rl, "ingress", "put", keys.relay_report(0)),
            (rl, "ingress", "liveliness_token", keys.relay_alive(0)),
            (rl, "egress", "declare_subscriber", keys.relayed(0)),
            (r0, "ingress", "declare_subscriber", keys.relayed(0)),
            (r0, "egress", "put", keys.relayed(0)),
            (sup, "ingress", "declare_subscriber", keys.relay_report_all),
            (sup, "egress", "put", keys.relay_report(0))]:
        assert allowed(acl, user, flow, message, key), (user, flow, message, key)
    # the pose keys are partitioned by cell: the robot's own in every cell, others' in none
    for cell in [(0, 0), (2, 3), (11, 7)]:
        assert allowed(acl, r0, "ingress", "put", keys.pose(0, cell))
        assert allowed(acl, r0, "ingress", "declare_subscriber", keys.pose_cell(cell))
        assert allowed(acl, r0, "egress", "put", keys.pose(1, cell))
        assert not allowed(acl, r0, "ingress", "put", keys.pose(1, cell))
        assert not allowed(acl, r0, "ingress", "put", keys.pose(10, cell))
    other = session.Keys("another-run")
    for user, flow, message, key in [
            (r0, "ingress", "put", keys.pose(1)), (r1, "ingress", "put", keys.pose(10)),
            (r0, "ingress", "put", keys.truth(1)), (r0, "ingress", "put", keys.cmd_all),
            (r0, "ingress", "put", keys.cmd(0)), (r0, "ingress", "delete", keys.pose(0)),
            (r0, "ingress", "liveliness_token", keys.robot_alive(1)),
            (r0, "ingress", "liveliness_token", keys.supervisor_alive),
            (r0, "ingress", "declare_subscriber", keys.truth_all),
            (r0, "ingress", "declare_subscriber", keys.cmd(1)),
            (r0, "ingress", "declare_subscriber", f"swarm/{RUN}/**"),
            (r0, "ingress", "declare_queryable", keys.pose(0)),
            (r0, "egress", "put", keys.cmd(1)), (r0, "egress", "put", keys.truth(1)),
            (r0, "ingress", "put", other.pose(0)),
            (sup, "ingress", "put", keys.pose(0)), (sup, "ingress", "put", keys.truth(0)),
            (sup, "ingress", "liveliness_token", keys.robot_alive(0)),
            (sup, "ingress", "put", keys.cmd(n)),  # no such robot
            (sup, "ingress", "put", other.cmd_all),
            ("robot-7", "ingress", "put", keys.pose(7)), ("intruder", "ingress", "put", keys.cmd_all),
            # a relay forwards poses: it forges none, commands none, and reads no truth
            (rl, "ingress", "put", keys.pose(0)), (rl, "ingress", "put", keys.cmd_all),
            (rl, "ingress", "put", keys.cmd(0)), (rl, "ingress", "put", keys.truth(0)),
            (rl, "ingress", "put", keys.relayed(n)), (rl, "ingress", "put", keys.relay_report(1)),
            (rl, "ingress", "declare_subscriber", keys.truth_all),
            (rl, "ingress", "liveliness_token", keys.robot_alive(0)),
            (security.relay_user(1), "ingress", "put", keys.relayed(1)),  # no such relay
            (r0, "ingress", "put", keys.relayed(0)), (sup, "ingress", "put", keys.relayed(0)),
            # a robot hears only what its relay delivers to it
            (r0, "ingress", "declare_subscriber", keys.relayed(1)), (r0, "egress", "put", keys.relayed(1)),
            (r0, "ingress", "declare_subscriber", keys.relayed_all)]:
        assert not allowed(acl, user, flow, message, key), (user, flow, message, key)
    # two relays (two routers): each delivers to its own router's robots, id % 2 == k
    two = security.acl(RUN, 4, relays=2)
    for k in range(2):
        for i in range(4):
            assert allowed(two, security.relay_user(k), "ingress", "put", keys.relayed(i)) == (i % 2 == k)


def test_secrets_are_private_and_one_user_per_file(tmp_path):
    d = tmp_path / "secrets"
    users = security.write_run_secrets(d, RUN, 3, tls_hosts=["10.0.0.5", "host-b.lab"])
    assert users == ["robot-0", "robot-1", "robot-2", "supervisor", "relay-0", "router"]
    assert stat.S_IMODE(d.stat().st_mode) == 0o700
    assert sorted(p.name for p in d.iterdir()) == sorted(
        [security.PASSWORDS, security.ACL, "ca.pem", "router.pem", "router.key"] + [f"{u}.cred" for u in users])
    assert all(stat.S_IMODE(p.stat().st_mode) == 0o600 for p in d.iterdir())
    # the router certificate: signed by the run's CA, naming loopback and the hosts asked for
    ca, cert = (x509.load_pem_x509_certificate((d / f).read_bytes()) for f in ("ca.pem", "router.pem"))
    cert.verify_directly_issued_by(ca)
    names = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert {str(n.value) for n in names} == {"127.0.0.1", "localhost", "10.0.0.5", "host-b.lab"}
    assert security.read_tls_files(d).cert == (d / "router.pem").resolve()
    other = tmp_path / "other"
    security.write_run_secrets(other, RUN, 3)
    os.replace(other / "ca.pem", d / "ca.pem")  # another run's CA beside this run's certificate
    with pytest.raises(security.SecurityError, match=f"{d / 'router.pem'}: not signed by {d / 'ca.pem'}"):
        security.read_tls_files(d)
    # each file named with what is wrong with it: unreadable by its mode, not PEM, not a key
    (d / "ca.pem").chmod(0o644)
    with pytest.raises(security.SecurityError, match=rf"{d / 'ca.pem'}: readable by others \(mode 0644\)"):
        security.read_tls_files(d)
    (d / "ca.pem").chmod(0o600)
    key = (d / "router.key").read_text()
    (d / "router.key").write_text((d / "router.pem").read_text())
    with pytest.raises(security.SecurityError, match=f"{d / 'router.key'}: not an unencrypted PEM private key"):
        security.read_tls_files(d)
    (d / "router.key").write_text(key)
    (d / "ca.pem").write_text("not a certificate")
    with pytest.raises(security.SecurityError, match=f"{d / 'ca.pem'}: not a PEM certificate"):
        security.read_tls_files(d)
    table = dict(line.split(":", 1) for line in (d / security.PASSWORDS).read_text().splitlines())
    creds = [security.read_credentials(security.cred_path(d, u)) for u in users]
    assert {c.user: c.password for c in creds} == table
    assert len(set(table.values())) == len(users) and min(map(len, table.values())) >= 32
    assert all(c.password not in repr(c) for c in creds)
    assert json.loads((d / security.ACL).read_text()) == security.acl(RUN, 3)
    with pytest.raises(security.SecurityError, match="not empty"):
        security.write_run_secrets(d, RUN, 3)  # a second run never overwrites the first's


@pytest.mark.parametrize("text, mode, match", [
    ("robot-0:pw\n", 0o644, r"readable by others \(mode 0644\); chmod 600"),
    ("robot-0\n", 0o600, r":1: expected user:password"),
    ("robot-0:pw\nrobot-1:pw\n", 0o600, "expected one line user:password, found 2"),
    ("", 0o600, "expected one line user:password, found 0")])
def test_bad_credential_files_are_refused_naming_the_file(tmp_path, text, mode, match):
    path = tmp_path / "robot-0.cred"
    path.write_text(text)
    os.chmod(path, mode)
    with pytest.raises(security.SecurityError, match=match) as exc:
        security.read_credentials(path)
    assert str(exc.value).startswith(str(path)) and "\n" not in str(exc.value)


def test_the_cli_refuses_bad_security_options_in_one_line(tmp_path):
    conf = tmp_path / "c.toml"
    C.save(C.load(None, ["swarm.n_robots=2"]), conf)
    open_cred = tmp_path / "robot-1.cred"
    open_cred.write_text("robot-1:pw\n")
    os.chmod(open_cred, 0o644)
    no_certs = tmp_path / "secrets"  # a run's secrets written before routers had certificates
    security.write_run_secrets(no_certs, RUN, 2)
    for name in ("ca.pem", "router.pem", "router.key"):
        (no_certs / name).unlink()
    cases = [(["router", "--secure-dir", str(tmp_path / "none")], f"{tmp_path / 'none' / 'passwords'}"),
             (["router", "--run", "x", "--robots", "2"], "--secure-dir"),
             (["router", "--secure-dir", str(tmp_path), "--run", "x"], "--run and --robots"),
             (["run", "--secure", "--connect", "tcp/127.0.0.1:7447"], "--secure"),
             (["relay", "--run", "x", "--connect", "tcp/127.0.0.1:7447", "--config", str(conf),
               "--share", "2/2"], "--share '2/2'"),
             (["router", "--secure-dir", str(tmp_path), "--connect", "tcp/127.0.0.1:7447"],
              "--connect tcp/127.0.0.1:7447: a secured router meshes over tls/ only"),
             (["router", "--listen", "tls/127.0.0.1:7448"], "tls/127.0.0.1:7448: a tls/ endpoint needs --secure-dir"),
             (["router", "--secure-dir", str(no_certs), "--listen", "tls/127.0.0.1:7448"],
              f"{no_certs / 'ca.pem'}: cannot read"),
             (["router", "--secure-dir", str(no_certs), "--connect", "tls/127.0.0.1:7448"],
              f"{no_certs / 'ca.pem'}: cannot read"),
             (["agent", "--id", "1", "--run", "x", "--connect", "tcp/127.0.0.1:7447", "--config", str(conf),
               "--credentials", str(open_cred)], f"{open_cred}: readable by others")]
    procs = [subprocess.Popen(swarm_cli(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for args, _ in cases]
    for p, (args, needle) in zip(procs, cases):
        out, err = p.communicate(timeout=60)
        assert p.returncode == 2, (args, err)
        assert needle in err and len(err.strip().splitlines()) == 1, (args, err)


@pytest.fixture
def secured(tmp_path):
    """A router process enforcing a fresh run's secrets: (endpoint, secret directory)."""
    d = tmp_path / "secrets"
    security.write_run_secrets(d, RUN, 3)
    router = runner.start_local_router(tmp_path, secure_dir=d)
    try:
        yield router.endpoint, d
    finally:
        children.stop_all([router])


def test_clients_without_or_with_wrong_credentials_are_refused(tmp_path, secured):
    endpoint, d = secured
    conf = tmp_path / "c.toml"
    C.save(C.load(None, ["swarm.n_robots=3", "run.connect_timeout_s=1"]), conf)
    wrong = tmp_path / "wrong.cred"
    security._write_secret(wrong, "robot-1:" + "x" * 32 + "\n")
    common = ["--run", RUN, "--connect", endpoint, "--config", str(conf)]
    refused = f"cannot reach a router at {endpoint} within 1 s"
    cases = [(["agent", "--id", "1", *common], 1, f"robot 1: {refused} ("),
             (["supervisor", *common, "--out", str(tmp_path / "run")], 1, f"supervisor: {refused} ("),
             (["agent", "--id", "1", *common, "--credentials", str(wrong)], 1,
              f"robot 1: {refused} as user robot-1 (are the credentials right?)"),
             (["agent", "--id", "1", *common, "--credentials", str(security.cred_path(d, "robot-0"))], 2,
              f"swarm agent: --credentials {security.cred_path(d, 'robot-0')}: user 'robot-0', but this "
              f"process logs in as 'robot-1'")]
    procs = [subprocess.Popen(swarm_cli(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              start_new_session=True) for args, _, _ in cases]
    # a user the router does not know, in this process
    with pytest.raises(zenoh.ZError):
        zenoh.open(session.config("client", connect=[endpoint], connect_timeout_s=1,
                                  auth=security.Credentials("mallory", "x" * 32)))
    for p, (args, status, start) in zip(procs, cases):
        _, err = p.communicate(timeout=60)
        assert p.returncode == status, (args, err)
        line = err.strip()
        assert "\n" not in line and line.startswith(start), (args, err)


def test_a_robot_cannot_forge_commands_poses_truth_or_liveliness(secured):
    """Forged messages sent before an allowed one from the same session would have arrived
    before it (one router, one ordered stream each way): the allowed one is the flush."""
    endpoint, d = secured
    keys = session.Keys(RUN)
    assert security.own(keys.pose_all, 0).endswith("/pose/**/0")
    fifo = lambda: zenoh.handlers.FifoChannel(256)
    with login(endpoint, d, "robot-1") as victim, login(endpoint, d, "supervisor") as sup, \
            login(endpoint, d, "robot-0") as robot:
        poses = victim.declare_subscriber(keys.pose_all, fifo())
        cmds = [victim.declare_subscriber(k, fifo()) for k in (keys.cmd(1), keys.cmd_all)]
        truth = sup.declare_subscriber(keys.truth_all, fifo())
        alive = sup.liveliness().declare_subscriber(keys.robot_alive_all, fifo(), history=True)
        nosy = victim.declare_subscriber(keys.truth_all, fifo())  # a robot may not read truth
        # the robot's own pose and truth do arrive
        seen = until(poses, b"own", lambda: robot.put(keys.pose(0), b"own"))
        seen_truth = until(truth, b"own", lambda: robot.put(keys.truth(0), b"own"))
        # the supervisor's commands do arrive
        seen_cmd = until(cmds[1], b"start", lambda: sup.put(keys.cmd_all, b"start"))

        for key in (keys.pose(1), keys.pose(2), keys.cmd_all, keys.cmd(1), keys.truth(1)):
            robot.put(key, b"forged")
        forged_tokens = [robot.liveliness().declare_token(k) for k in (keys.robot_alive(1),
                                                                        keys.supervisor_alive)]
        own_token = robot.liveliness().declare_token(keys.robot_alive(0))
        robot.put(keys.truth(0), b"flush")
        robot.put(keys.pose(0), b"flush")
        seen += until(poses, b"flush", lambda: None)
        seen_truth += until(truth, b"flush", lambda: None)
        live = []
        deadline = time.monotonic() + 20
        while keys.robot_alive(0) not in live:  # tokens are ordered among themselves too
            assert time.monotonic() < deadline, f"own token not seen; got {live}"
            live += [str(s.key_expr) for s in iter(alive.try_recv, None)]
            time.sleep(0.005)
        # the pose flush reached the victim after the forged commands would have (same
        # sender, same stream to the victim), so whatever of them got through is queued now
        seen_cmd += drain(cmds[1])
        heard_own_cmd = drain(cmds[0])
        nosy_heard = drain(nosy)
        for entity in (*forged_tokens, own_token, poses, *cmds, truth, alive, nosy):
            entity.undeclare()
    assert {k for k, _ in seen} == {keys.pose(0)} and b"forged" not in {p for _, p in seen}
    assert {k for k, _ in seen_truth} == {keys.truth(0)}
    assert live == [keys.robot_alive(0)]
    assert {p for _, p in seen_cmd} == {b"start"} and heard_own_cmd == [] and nosy_heard == []


@pytest.mark.integration
def test_a_secure_run_converges(tmp_path):
    """Secured on one router (two, relayed: the next test)."""
    out = tmp_path / "run"
    r = subprocess.run(swarm_cli("run", "--secure", "--set", "swarm.n_robots=3", "--set",
                                 "run.duration_s=20", "--out", str(out)),
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    s = read_summary(out)
    assert s["converged"] and s["alive"] == [0, 1, 2] and s["lost"] == [] and s["delivered"] > 0
    assert s["malformed"] == 0
    assert "users and ACL of" in (out / "logs" / "router.log").read_text()
    secret_dir = out / "secrets"
    assert stat.S_IMODE(secret_dir.stat().st_mode) == 0o700
    files = list(secret_dir.iterdir())
    assert {security.PASSWORDS, security.ACL, "supervisor.cred", "robot-0.cred"} <= {p.name for p in files}
    assert all(stat.S_IMODE(p.stat().st_mode) == 0o600 for p in files)


@pytest.mark.integration
def test_a_secured_run_across_two_routers_matches_the_simulation(tmp_path):
    """test_mesh's scenario, secured and relayed: the routers' link is mutual TLS with the run's
    certificates, and relay-1 serves router 1's robots with its own rights."""
    run_across_two_routers(tmp_path, relay=True, secure=True)
    assert "its certificates on tls/" in (tmp_path / "emu" / "logs" / "router-1.log").read_text()


@pytest.mark.integration
def test_a_router_with_another_runs_certificate_cannot_join_the_mesh(tmp_path):
    """An intruding router holds the run's passwords, ACL and router login, but a certificate
    of another run's CA: the run's router refuses its link, so its clients' poses never reach
    the run's subscribers, while those of a router with the run's certificate do (the
    control). The wait ends on an event: the intruder gives up on its link and exits."""
    d, stolen = tmp_path / "secrets", tmp_path / "intruder"
    security.write_run_secrets(d, RUN, 3)
    security.write_run_secrets(stolen, "another-run", 3)
    for name in (security.PASSWORDS, security.ACL, "robot-2.cred", "router.cred"):
        (stolen / name).unlink()
        security._write_secret(stolen / name, (d / name).read_text())
    first = runner.start_local_router(tmp_path, secure_dir=d, mesh_listen=True)
    log = tmp_path / "intruder.log"
    intruder_ep = f"tcp/127.0.0.1:{session.free_port()}"
    with open(log, "wb") as fh:
        intruder = subprocess.Popen(swarm_cli("router", "--listen", intruder_ep, "--connect", first.mesh_endpoint,
                                              "--secure-dir", str(stolen), "--mesh-timeout", "10",
                                              "--until-stdin-closes"),
                                    stdin=subprocess.PIPE, stdout=fh, stderr=fh, start_new_session=True)
    routers = [first, children.Child("intruder", intruder, log)]
    keys = session.Keys(RUN)
    try:
        with login(intruder_ep, stolen, "robot-2") as outsider:  # while its router lives
            routers.append(runner.start_local_router(tmp_path, mesh=(first.mesh_endpoint,), secure_dir=d,
                                                     name="router 1"))
            with login(first.endpoint, d, "robot-0") as listener, \
                    login(routers[2].endpoint, d, "robot-1") as member:
                poses = listener.declare_subscriber(keys.pose_all, zenoh.handlers.FifoChannel(1024))
                seen = until(poses, b"member", lambda: (member.put(keys.pose(1), b"member"),
                                                         outsider.put(keys.pose(2), b"outsider")))
                deadline = time.monotonic() + 60
                while intruder.poll() is None:
                    assert time.monotonic() < deadline, "the intruding router never gave up"
                    outsider.put(keys.pose(2), b"outsider")
                    time.sleep(0.02)
                    seen += drain(poses)
                seen += drain(poses)
                poses.undeclare()
    finally:
        children.stop_all(routers)
    assert {k for k, _ in seen} == {keys.pose(1)}
    assert intruder.returncode == 1, log.read_text()
    assert f"no router reached at {first.mesh_endpoint} within 10 s (are its ca.pem and router.pem of " \
           "this run?)" in log.read_text()


def test_a_router_that_cannot_start_exits_cleanly_with_one_line(tmp_path):
    """An ACL zenoh refuses (a policy naming a missing rule): one line and status 1, not an
    abort at interpreter exit from the stdin watcher the runner asks for."""
    d = tmp_path / "secrets"
    security.write_run_secrets(d, RUN, 2)
    acl = json.loads((d / security.ACL).read_text())
    acl["rules"] = acl["rules"][1:]
    (d / security.ACL).write_text(json.dumps(acl))
    endpoint = f"tcp/127.0.0.1:{session.free_port()}"
    log = tmp_path / "router.log"
    with open(log, "wb") as fh:  # stdin stays open until the router has exited, as in a run
        p = subprocess.Popen(swarm_cli("router", "--listen", endpoint, "--until-stdin-closes",
                                       "--secure-dir", str(d)), stdin=subprocess.PIPE, stdout=fh, stderr=fh)
    try:
        rc = p.wait(timeout=60)
    finally:
        p.stdin.close()
    err = log.read_text()
    assert rc == 1, err
    assert err.strip().startswith(f"router: cannot start on {endpoint}: ") and "does not exist" in err
    assert len(err.strip().splitlines()) == 1, err


def test_a_router_stopped_by_a_signal_exits_cleanly(tmp_path):
    log = tmp_path / "router.log"
    with open(log, "wb") as fh:
        p = subprocess.Popen(swarm_cli("router", "--listen", f"tcp/127.0.0.1:{session.free_port()}",
                                       "--until-stdin-closes"), stdin=subprocess.PIPE, stdout=fh, stderr=fh)
    try:
        deadline = time.monotonic() + 30
        while b"listening" not in log.read_bytes():
            assert p.poll() is None and time.monotonic() < deadline, log.read_text()
            time.sleep(0.02)
        p.terminate()
        assert p.wait(timeout=30) == 0, log.read_text()
    finally:
        p.stdin.close()
        if p.poll() is None:
            p.kill()
            p.wait()
    assert "Fatal" not in log.read_text()


def test_a_secured_run_started_by_hand_as_across_hosts(tmp_path):
    """The README's several-hosts commands with security on: the router writes the secrets,
    each process logs in with its own .cred file. A crash checks that a per-robot command and
    a liveliness DELETE get through the ACL."""
    endpoint, d = f"tcp/127.0.0.1:{session.free_port()}", tmp_path / "secrets"
    conf = tmp_path / "config.toml"
    C.save(C.load(None, ["swarm.n_robots=3", "run.duration_s=4",
                         'failures=[{at_s = 1, robots = [2], mode = "crash"}]']), conf)
    log = tmp_path / "router.log"
    with open(log, "wb") as fh:
        router = subprocess.Popen(swarm_cli("router", "--listen", endpoint, "--secure-dir", str(d),
                                            "--run", "byhand", "--robots", "3", "--routers", "2"),
                                  stdout=fh, stderr=fh, start_new_session=True)
    procs = [router]
    try:
        deadline = time.monotonic() + 30
        while b"listening" not in log.read_bytes():
            assert router.poll() is None and time.monotonic() < deadline, log.read_text()
            time.sleep(0.02)
        assert "one .cred file per process" in log.read_text()
        # a relay user per router of the mesh it is to be, relay k serving robots k, k + 2, ...
        assert {f.name for f in d.glob("relay-*.cred")} == {"relay-0.cred", "relay-1.cred"}
        common = ["--run", "byhand", "--connect", endpoint, "--config", str(conf)]
        sup = subprocess.Popen(swarm_cli("supervisor", *common, "--out", str(tmp_path / "run"),
                                         "--credentials", str(d / "supervisor.cred")), start_new_session=True)
        robots = [subprocess.Popen(swarm_cli("agent", "--id", str(i), *common, "--credentials",
                                             str(d / f"robot-{i}.cred")), start_new_session=True)
                  for i in range(3)]
        procs += [sup, *robots]
        assert sup.wait(timeout=120) == 0
        assert [r.wait(timeout=30) for r in robots] == [0, 0, -signal.SIGKILL]
        s = read_summary(tmp_path / "run")
        assert s["alive"] == [0, 1] and s["delivered"] > 0 and s["lost"] == [] and s["malformed"] == 0
        detected = [e for e in read_events(tmp_path / "run" / "events.jsonl") if e["event"] == "failure_detected"]
        assert [(e["robot"], e["by"]) for e in detected] == [(2, "liveliness")]
    finally:
        children.stop_all([children.Child(str(p.pid), p, log) for p in procs], grace=5)
