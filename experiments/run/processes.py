"""The run's own processes as commands: ``swarm router | relay | agent | supervisor``.

:data:`COMMANDS` is the one table of them: each entry adds its subcommand to a parser and
names the function that runs it. The ``swarm`` command line (``experiments.cli``) adds them
beside the user's commands; the runner starts them as ``python -m
swarm_emulator.experiments.run.processes ...``; the fork server parses a robot's arguments with
:func:`parser` and runs it with :func:`dispatch`, in the forked process, as the command line
would. So a robot is the same code however it was started, and nothing here knows the CLI.

Each function loads the run's resolved ``config.toml`` and hands it to its process's
``main``. The law a scenario names is built once in each process that uses it (a robot, the
supervisor), not also when the file is loaded: whoever wrote the file (``swarm run``, a sweep)
checked it builds, and a file given by hand that names a broken law fails here in one line.

The imports of each process's own module sit inside its function: ``swarm sim`` and ``swarm
--help`` build these parsers too, and must not pay for zenoh, the router or the robot.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from swarm_emulator.agent import laws
from swarm_emulator.experiments import config as config_mod
from swarm_emulator.experiments.run.directory import new_run_dir

EXIT_BAD_INPUT = 2  # a bad config, option or file: one line naming it
EXIT_RUN_FAILED = 1  # a run, or an OS call (a full disk), failed


def endpoint(text: str) -> str:
    """A zenoh endpoint as given to --connect or --listen, or a ConfigError naming it."""
    from swarm_emulator.netmodel import session  # start-up: loads zenoh

    try:
        return session.check_endpoint(text)
    except ValueError as exc:
        raise config_mod.ConfigError(str(exc)) from None


def run_id(text: str) -> str:
    """A run id usable as the run's key space, or a ConfigError naming --run."""
    from swarm_emulator.netmodel import session  # start-up: loads zenoh

    try:
        session.Keys(text)
    except ValueError as exc:
        raise config_mod.ConfigError(f"--run: {exc}") from None
    return text


def credentials(path: str | None, user: str):
    """The credentials in ``path`` (None without one), which must be ``user``'s: the router's
    ACL gives each user only its own keys, so another's would fail later and obscurely."""
    from swarm_emulator.netmodel import security  # start-up: loads cryptography

    if path is None:
        return None
    try:
        cred = security.read_credentials(Path(path))
    except security.SecurityError as exc:
        raise config_mod.ConfigError(f"--credentials {exc}") from None
    if cred.user != user:
        raise config_mod.ConfigError(f"--credentials {path}: user {cred.user!r}, but this process "
                                     f"logs in as {user!r}")
    return cred


def _run_config(path: str) -> config_mod.Config:
    return config_mod.load(path, check_law=False)  # built once, by the process that uses it


def _law(cfg: config_mod.Config):
    try:
        return laws.make_law(cfg)
    except ValueError as exc:
        raise config_mod.ConfigError(str(exc)) from None


# ---- the commands ------------------------------------------------------------------------------


def _router(args) -> int:
    from swarm_emulator.netmodel import router, security  # start-up: loads zenoh

    listen = [endpoint(e) for e in args.listen or ["tcp/127.0.0.1:7447"]]
    mesh = [endpoint(e) for e in args.connect]
    if not args.mesh_timeout > 0:
        raise config_mod.ConfigError(f"--mesh-timeout {args.mesh_timeout:g}: must be > 0")
    if args.tls_host and args.run is None:
        raise config_mod.ConfigError("--tls-host goes into the certificates --run/--robots write")
    if (args.run is None) != (args.robots is None):
        raise config_mod.ConfigError("--run and --robots go together (they write fresh secrets)")
    if args.run is not None:
        if args.secure_dir is None:
            raise config_mod.ConfigError("--run/--robots write secrets into --secure-dir DIR: give it")
        if args.robots < 1:
            raise config_mod.ConfigError(f"--robots {args.robots}: must be >= 1")
        if args.routers < 1:
            raise config_mod.ConfigError(f"--routers {args.routers}: must be >= 1")
        try:
            security.write_run_secrets(Path(args.secure_dir), run_id(args.run), args.robots,
                                       relays=args.routers, tls_hosts=args.tls_host)
        except security.SecurityError as exc:
            raise config_mod.ConfigError(f"--secure-dir {exc}") from None
        print(f"router: wrote passwords, ACL, one .cred file per process and the routers' "
              f"certificates for run {args.run} into {args.secure_dir}; give each host only its own "
              f".cred file, and each further router passwords, acl.json, router.cred, ca.pem, "
              f"router.pem and router.key", file=sys.stderr)
    return router.main(listen, until_stdin_closes=args.until_stdin_closes, connect=mesh,
                       mesh_timeout_s=args.mesh_timeout,
                       secure_dir=None if args.secure_dir is None else Path(args.secure_dir))


def _agent(args) -> int:
    from swarm_emulator.agent import robot  # start-up: loads zenoh
    from swarm_emulator.netmodel import security  # start-up: loads cryptography

    cfg = _run_config(args.config)
    return robot.main(cfg, args.id, run_id(args.run), [endpoint(e) for e in args.connect],
                      auth=credentials(args.credentials, security.robot_user(args.id)),
                      # "auto" is resolved by swarm run, which writes its choice into the run's
                      # config.toml; a robot started by hand relays only when told to
                      relay=args.relay or cfg.network.transport == "relay",
                      ready=getattr(args, "ready", None),  # set by the fork server
                      law=_law(cfg))


def _relay(args) -> int:
    from swarm_emulator.agent.robot import PHASE_SLOTS  # start-up: loads zenoh
    from swarm_emulator.netmodel import relay, security  # start-up: loads zenoh

    cfg = _run_config(args.config)
    k, sep, of = args.share.partition("/")
    if not (sep and k.isdigit() and of.isdigit() and int(k) < int(of)):
        raise config_mod.ConfigError(f"--share {args.share!r}: expected K/OF with 0 <= K < OF, e.g. 0/1")
    auth = credentials(args.credentials, security.relay_user(int(k)))
    return relay.main(cfg.network, cfg.swarm.n_robots, cfg.swarm.seed, cfg.control.rate_hz, PHASE_SLOTS,
                      run_id(args.run), [endpoint(e) for e in args.connect], (int(k), int(of)),
                      cfg.run.watchdog_s, cfg.run.startup_timeout_s, cfg.run.connect_timeout_s, auth=auth)


def _supervisor(args) -> int:
    from swarm_emulator.netmodel import security  # start-up: loads cryptography
    from swarm_emulator.supervisor import supervisor  # start-up: loads zenoh

    cfg = _run_config(args.config)
    law = _law(cfg)
    auth = credentials(args.credentials, security.SUPERVISOR)
    # may exist: the runner creates it and puts config.toml there, which the robots are reading
    run_dir = Path(args.out) if args.out else new_run_dir(None, "run")
    run_dir.mkdir(parents=True, exist_ok=True)
    if not (run_dir / "config.toml").exists():
        config_mod.save(cfg, run_dir / "config.toml")
    view = None if args.view is None else _view_url(args.view)
    return supervisor.main(cfg, run_id(args.run), [endpoint(e) for e in args.connect], run_dir,
                           args.launched_at, auth=auth, law=law, view=view)


def _view_url(text: str) -> str:
    from swarm_emulator.supervisor import view  # start-up: only for --view

    try:
        return view.check_url(text)
    except view.ViewError as exc:
        raise config_mod.ConfigError(str(exc)) from None


def _add_router(sub) -> None:
    p = sub.add_parser("router", help="a zenoh router (one per run or shared by several runs)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="endpoint to listen on (default: tcp/127.0.0.1:7447; tcp/0.0.0.0:PORT for other "
                        "hosts; repeatable: a secured router also listens on tls/HOST:PORT for other routers)")
    p.add_argument("--connect", "--mesh", action="append", default=[], metavar="ENDPOINT",
                   help="another router to mesh with, e.g. on another host (repeatable; with "
                        "--secure-dir a tls/ endpoint)")
    p.add_argument("--mesh-timeout", type=float, default=20.0, metavar="S",
                   help="with --connect: exit 1 if no router is linked within S seconds (default: %(default)g)")
    p.add_argument("--until-stdin-closes", action="store_true",
                   help="also exit when stdin reaches its end (the runner holds it as a pipe)")
    p.add_argument("--secure-dir", metavar="DIR",
                   help="admit only the users of DIR/passwords and enforce DIR/acl.json "
                        "(each process then needs --credentials DIR/<user>.cred)")
    p.add_argument("--run", help="with --robots: first write fresh secrets for this run id into "
                                 "the new or empty --secure-dir")
    p.add_argument("--robots", type=int, metavar="N", help="with --run: the run's swarm.n_robots")
    p.add_argument("--routers", type=int, default=1, metavar="K",
                   help="with --run: the run's routers, one relay user relay-0 .. relay-(K-1) each "
                        "(relay k serves the robots with id %% K == k; default: 1)")
    p.add_argument("--tls-host", action="append", default=[], metavar="HOST",
                   help="with --run: a name or address other routers dial this run's routers by, "
                        "written into the routers' certificate besides 127.0.0.1 and localhost (repeatable)")
    p.set_defaults(func=_router)


def _add_relay(sub) -> None:
    p = sub.add_parser("relay", help="run the network model of a router's robots and put each "
                                     "robot what reaches it (swarm run --relay starts one "
                                     "per router)")
    _add_client_args(p)
    p.add_argument("--share", default="0/1", metavar="K/OF",
                   help="serve only robots with id %% OF == K, those of router K of OF "
                        "(default: %(default)s, every robot)")
    p.add_argument("--credentials", metavar="FILE",
                   help="log in to a secured router with this file (relay-K.cred from the "
                        "router's --secure-dir)")
    p.set_defaults(func=_relay)


def _add_agent(sub) -> None:
    p = sub.add_parser("agent", help="one robot process")
    p.add_argument("--id", type=int, required=True, help="robot id, 0 .. swarm.n_robots - 1")
    p.add_argument("--relay", action="store_true",
                   help="take the other robots' poses from the run's relay, which "
                        "decides this robot's network")
    _add_client_args(p, "robot-<id>")
    p.set_defaults(func=_agent)


def _add_supervisor(sub) -> None:
    p = sub.add_parser("supervisor", help="the supervisor process")
    _add_client_args(p, "supervisor")
    p.add_argument("--out", help="run directory (created if missing)")
    p.add_argument("--launched-at", type=float, metavar="UNIX_TIME",
                   help="when the run was launched, for the summary's startup_s "
                        "(default: when this process started; the runner passes its own)")
    p.add_argument("--view", metavar="URL",
                   help="also stream the recording to the rerun viewer at URL, "
                        "rerun+http://HOST:PORT/proxy (a viewer gone or silent: the run goes on)")
    p.set_defaults(func=_supervisor)


def _add_client_args(p: argparse.ArgumentParser, user: str | None = None) -> None:
    """What every process of a run is told: its run id, its router, the run's config, and
    (``user``: the name of its .cred file) its credentials."""
    p.add_argument("--run", required=True, help="run id: the key namespace shared by one run's processes")
    p.add_argument("--connect", action="append", required=True, metavar="ENDPOINT",
                   help="router endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--config", required=True, help="the run's resolved config.toml")
    if user is not None:
        p.add_argument("--credentials", metavar="FILE",
                       help="log in to a secured router with this file's one line user:password "
                            f"(mode 0600; {user}.cred from the router's --secure-dir)")


# name -> what adds its subcommand to a parser's subparsers
COMMANDS = {"router": _add_router, "relay": _add_relay, "agent": _add_agent, "supervisor": _add_supervisor}


def add_commands(sub) -> None:
    """Add the process commands to ``sub``, an ``ArgumentParser``'s subparsers."""
    for add in COMMANDS.values():
        add(sub)


def parser() -> argparse.ArgumentParser:
    """A ``swarm`` parser of the process commands alone (the fork server's)."""
    p = argparse.ArgumentParser(prog="swarm")
    add_commands(p.add_subparsers(dest="command", required=True))
    return p


def dispatch(args: argparse.Namespace) -> int:
    """Run a parsed ``swarm`` command, any of them: every expected failure (a bad config, a
    full disk) is one line on stderr and a non-zero exit status."""
    try:
        return args.func(args)
    except config_mod.ConfigError as exc:
        print(f"swarm {args.command}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:  # a full disk, a file-size limit: records.WriteError names the file
        print(f"swarm {args.command}: {exc}", file=sys.stderr)
        return EXIT_RUN_FAILED


def main(argv: list[str] | None = None) -> int:
    return dispatch(parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
