"""The ``swarm`` command line. Parsing lives here; each subcommand calls one ``main``-style
function, and every expected failure (bad config, an existing --out, a process that died, a
full disk) is one line on stderr and a non-zero exit status."""

from __future__ import annotations

import argparse
import shutil
import signal
import sys
import time
import uuid
from pathlib import Path

from swarm_emulator.experiments import config as config_mod
from swarm_emulator.supervisor import fidelity
from swarm_emulator.supervisor.records import WriteError

EXIT_BAD_INPUT = 2
EXIT_RUN_FAILED = 1
EXIT_INTERRUPTED = 130
EXIT_CHECK_FAILED = 1  # swarm check-law: some property failed


def new_run_dir(out: str | None, kind: str, overwrite: bool = False) -> Path:
    """The run directory: ``--out`` (must be new or empty, unless ``overwrite``: then what is
    there is deleted) or ``runs/<kind>-<time>-<id>``."""
    if out is None:
        path = Path("runs") / f"{kind}-{time.strftime('%Y%m%d-%H%M%S')}-{uuid.uuid4().hex[:6]}"
    else:
        path = Path(out)
        if path.exists() and (not path.is_dir() or any(path.iterdir())):
            if not overwrite:
                raise config_mod.ConfigError(f"--out {path}: exists and is not an empty directory "
                                             "(--overwrite replaces it)")
            replace_dir(path)
    path.mkdir(parents=True, exist_ok=True)
    return path


# What swarm writes at the top of a run (config.toml...), sweep (results.csv, runs/) or
# reproduce directory (costs.csv, or fig5/<scenario>/ before its first figure is drawn).
OURS = ("config.toml", "summary.json", "metrics.csv", "results.csv", "runs", "costs.csv")


def replace_dir(path: Path) -> None:
    """Delete ``path`` for --overwrite, but only a directory swarm wrote: a typo in --out must
    not cost a home directory."""
    if not path.is_dir():
        raise config_mod.ConfigError(f"--out {path}: exists and is not a directory")
    here = Path.cwd().resolve()
    ours = any((path / name).exists() for name in OURS) or any(path.glob("fig*/*/config.toml"))
    if not ours or here == path.resolve() or path.resolve() in here.parents:
        raise config_mod.ConfigError(f"--out {path}: --overwrite deletes only a directory swarm "
                                     "wrote, and this is not one (or holds the working directory)")
    shutil.rmtree(path)


def _draw(figures, run_dir: Path) -> None:
    """The run's figures; a full disk is one line naming the directory (matplotlib's error
    does not name the file)."""
    try:
        figures.draw(run_dir)
    except OSError as exc:
        raise WriteError(f"{run_dir}: cannot write its figures ({exc.strerror or exc}); "
                         "the run's records are kept") from None


def outcome(summary: dict) -> str:
    """How a run ended, as the CLI's last line (and ``api.Run``'s repr) says it."""
    state = f"converged at t = {summary['t_converged']:.1f} s" if summary["converged"] else \
        f"not converged by t = {summary['t_end']:.1f} s"
    if summary.get("convergence_note"):
        state += f" ({summary['convergence_note']})"
    errors = {k: n for k, n in summary.get("law_errors", {}).items() if n}
    failed = "; law errors " + ", ".join(f"{k} {n}" for k, n in errors.items()) + \
        " (ticks left out; logs/robot-<id>.log)" if errors else ""
    return f"{state}; H {summary['H_initial']:.6g} -> {summary['H_final']:.6g}{failed}"


def _scenario(text: str | None) -> Path | None:
    return None if text is None else config_mod.scenario_path(text)


def _messages(summary: dict) -> str:
    delay = "" if summary["delay_mean_ms"] is None else \
        f", delay {summary['delay_mean_ms']:.2f} +- {summary['delay_std_ms']:.2f} ms " \
        f"(p99 {summary['delay_p99_ms']:.1f})"
    return (f"messages sent {summary['sent']}, delivered {summary['delivered']}, "
            f"lost {summary['dropped_loss']}, out of range {summary['dropped_range']}{delay}")


def _add_config_args(p: argparse.ArgumentParser, out: bool = True,
                     example: str = "network.loss=0.3") -> None:
    p.add_argument("config", nargs="?", help="scenario TOML (default: the built-in figure-5 scenario)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help=f"override a config key, e.g. --set {example} (repeatable)")
    if not out:
        return
    p.add_argument("--out", help="run directory to create (default: runs/<kind>-<time>-<id>)")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it holds a run")


def _sim(args) -> int:
    from swarm_emulator.experiments import figures, sim

    cfg = config_mod.load(_scenario(args.config), args.overrides)
    run_dir = new_run_dir(args.out, "sim", args.overwrite)
    start = time.perf_counter()
    summary = sim.simulate(cfg, run_dir)
    wall = time.perf_counter() - start
    _draw(figures, run_dir)
    print(f"{run_dir}: {outcome(summary)}; {len(summary['alive'])}/{summary['n_robots']} alive; "
          f"{_messages(summary)}; {summary['steps']} steps in {wall:.2f} s")
    return 0


def _check_law(args) -> int:
    from swarm_emulator.agent import conformance

    cfg = config_mod.load(_scenario(args.config), args.overrides, values={"control.law": args.law})
    start = time.perf_counter()
    try:
        verdicts = conformance.check_law(cfg)
    except ValueError as exc:  # its constructor failed this time, though it built when loaded
        raise config_mod.ConfigError(str(exc)) from None
    wall = time.perf_counter() - start
    for v in verdicts:
        print(f"{'PASS' if v.passed else 'FAIL'} {v.name}: {v.detail}")
    failed = [v.name for v in verdicts if not v.passed]
    if failed:
        print(f"{args.law}: {len(verdicts) - len(failed)} of {len(verdicts)} properties pass; "
              f"fails {', '.join(failed)} ({wall:.2f} s)")
        return EXIT_CHECK_FAILED
    print(f"{args.law}: all {len(verdicts)} properties pass ({wall:.2f} s)")
    return 0


def _run(args) -> int:
    from swarm_emulator.experiments import capacity, figures, runner

    cfg = config_mod.load(_scenario(args.config), args.overrides)
    if args.connect:
        _endpoint(args.connect)
        if args.secure:
            raise config_mod.ConfigError("--secure starts its own router with fresh secrets; with "
                                         "--connect, start that router with --secure-dir instead")
    if args.routers < 1 or (args.connect and args.routers != 1):
        raise config_mod.ConfigError(f"--routers {args.routers}: must be >= 1, and 1 with --connect")
    if args.cluster is not None:
        from swarm_emulator.experiments import cluster

        cluster.check_address(args.cluster)
        cluster.require()  # before the run directory is made: a missing extra is one line
        for given, flag in ((args.connect, "--connect"), (args.routers != 1, "--routers"),
                            (args.secure, "--secure")):
            if given:
                raise config_mod.ConfigError(f"--cluster with {flag}: a run on a cluster starts a router "
                                             "per worker and one here (not yet with --secure: the workers would need the "
                                             "run's certificates)")
    run_dir = new_run_dir(args.out, "run", args.overwrite)
    cfg, relay = runner.transport(cfg, True if args.relay else None)
    # the estimate is of this machine's cores: on a cluster the robots run elsewhere
    if args.cluster is None and (too_much := capacity.warning(cfg, relay)) is not None:
        print(f"swarm run: {too_much}", file=sys.stderr)
    print(f"swarm run: {cfg.swarm.n_robots} robots, {cfg.control.law}"
          f"{f' alpha = {cfg.alpha:g}' if cfg.control.law in ('mixing', 'voronoi') else ''}, "
          f"{cfg.network.transport} transport"
          f"{f' on the workers of {args.cluster}' if args.cluster else ''}; run directory {run_dir}",
          file=sys.stderr)

    _interrupt_on_signals()
    try:
        if args.cluster is not None:
            from swarm_emulator.experiments import cluster_run

            summary = cluster_run.run(cfg, run_dir, args.cluster, progress=runner.Progress(), relay=relay)
        else:
            summary = runner.run(cfg, run_dir, connect=args.connect, progress=runner.Progress(),
                                 routers=args.routers, secure=args.secure, relay=relay)
    except runner.RunError as exc:
        print(f"swarm run: {exc}", file=sys.stderr)
        return EXIT_RUN_FAILED
    except KeyboardInterrupt:
        print("swarm run: interrupted; all processes of the run were stopped", file=sys.stderr)
        return EXIT_INTERRUPTED
    _draw(figures, run_dir)
    print(f"{run_dir}: {outcome(summary)}; {len(summary['alive'])}/{summary['n_robots']} alive; "
          f"{_messages(summary)}; start-up {summary['startup_s']:.1f} s; "
          f"{fidelity.describe(summary.get('fidelity'))}")
    return 0


def _interrupt_on_signals() -> None:
    """Ctrl-C, a kill or a closed terminal all end a run the same way. SIGINT is set too: a
    process started in the background of a non-interactive shell inherits it ignored, and
    Python then leaves it ignored."""
    def interrupt(signum, frame):
        raise KeyboardInterrupt

    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, interrupt)


def _sweep(args) -> int:
    from swarm_emulator.experiments import sweep

    spec = sweep.load_sweep(sweep.sweep_path(args.sweep))
    if args.jobs is not None and args.jobs < 1:
        raise config_mod.ConfigError(f"--jobs {args.jobs}: must be >= 1")
    if args.cluster and args.jobs is not None:
        raise config_mod.ConfigError("--jobs: not with --cluster (there the workers' threads and "
                                     "robots resources decide how many run at once)")
    if args.keep_remote is not None and not args.cluster:
        raise config_mod.ConfigError("--keep-remote: only with --cluster (a local sweep's run "
                                     "directories are in --out already)")
    client = None
    if args.cluster:  # before --overwrite deletes anything: the scheduler must answer first
        from swarm_emulator.experiments import cluster

        client = cluster.connect(args.cluster)
    try:
        return _sweep_on(args, spec, client)
    finally:
        if client is not None:
            client.close()


def _sweep_on(args, spec, client) -> int:
    """``swarm sweep`` once its file is read and its cluster, if any, connected."""
    from tqdm import tqdm

    from swarm_emulator.experiments import figures, sweep

    out = Path(args.out) if args.out else Path("sweeps") / \
        f"{Path(args.sweep).stem}-{args.backend}-{time.strftime('%Y%m%d-%H%M%S')}"
    if args.resume and args.overwrite:
        raise config_mod.ConfigError("--resume keeps a sweep's rows and --overwrite deletes them: "
                                     "give one of them")
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not args.resume:
        if not args.overwrite:
            raise config_mod.ConfigError(f"--out {out}: exists and is not empty (use --resume to "
                                         "continue it, or --overwrite to replace it)")
        replace_dir(out)
    cells = sweep.expand(spec)
    done = len(sweep.read_results(out / "results.csv")) if args.resume else 0
    jobs = args.jobs
    if client is not None:
        from swarm_emulator.experiments import cluster

        where = f"on the cluster at {args.cluster} ({cluster.describe(client)})"
    else:
        jobs = jobs or sweep.default_jobs(args.backend, sweep.largest_swarm(spec))
        where = f"{jobs} at once"
    print(f"swarm sweep: {len(cells)} runs ({len(cells) // len(spec.seeds)} cells x "
          f"{len(spec.seeds)} seeds) on the {args.backend} backend, {where}; {out}",
          file=sys.stderr)
    _interrupt_on_signals()
    start = time.perf_counter()
    with tqdm(total=len(cells), initial=min(done, len(cells)), unit="run", file=sys.stderr) as bar:
        def status(running: int, failed: int) -> None:
            bar.set_postfix_str(f"running {running}, failed {failed}")

        try:
            rows = sweep.run_sweep(spec, out, args.backend, jobs, args.resume,
                                   progress=lambda row: bar.update(), client=client,
                                   keep_remote=args.keep_remote, status=status)
        except KeyboardInterrupt:
            bar.close()
            print(f"swarm sweep: interrupted; finished rows are in {out / 'results.csv'}; "
                  f"continue with --resume"
                  + ("; the cluster's runs were cancelled" if client else ""), file=sys.stderr)
            return EXIT_INTERRUPTED
        except sweep.CellFailed as exc:
            bar.close()
            print(f"swarm sweep: {exc}; the finished rows are kept, --resume retries the rest",
                  file=sys.stderr)
            return EXIT_RUN_FAILED
    figures.draw_sweep(out, sweep.read_results(out / "results.csv"), spec.keys)
    converged = sum(1 for r in rows if str(r["converged"]) == "True")
    degraded = sum(1 for r in rows if r.get("fidelity") == "degraded")
    print(f"{out}: {len(rows)} runs, {converged} converged, in {time.perf_counter() - start:.0f} s; "
          f"results.csv and figures/"
          + (f"; {degraded} emulated runs degraded (results.csv: fidelity_reasons)" if degraded else ""))
    return 0


def _reproduce(args) -> int:
    from swarm_emulator.experiments import reproduce

    out = new_run_dir(args.out, f"reproduce-{args.figure}", args.overwrite)
    _interrupt_on_signals()
    try:
        rows = reproduce.reproduce(args.figure, out, args.backend)
    except KeyboardInterrupt:
        print("swarm reproduce: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    for r in rows:
        print(f"{r['figure']} {r['scenario']}: H {r['H_initial']:.6g} -> {r['H_final']:.6g}, "
              f"{'converged at t = %.1f s' % r['t_converged'] if r['converged'] else 'not converged'}")
    print(f"{out}: {', '.join(sorted(p.name for p in out.glob('*.png')))}")
    return 0


def _endpoint(text: str) -> str:
    from swarm_emulator.netmodel import session

    try:
        return session.check_endpoint(text)
    except ValueError as exc:
        raise config_mod.ConfigError(str(exc)) from None


def _router(args) -> int:
    from swarm_emulator.netmodel import router, security

    listen = [_endpoint(e) for e in args.listen or ["tcp/127.0.0.1:7447"]]
    mesh = [_endpoint(e) for e in args.connect]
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
            security.write_run_secrets(Path(args.secure_dir), _run_id(args.run), args.robots,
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


def _credentials(path: str | None, user: str):
    """The credentials in ``path`` (None without one), which must be ``user``'s: the router's
    ACL gives each user only its own keys, so another's would fail later and obscurely."""
    from swarm_emulator.netmodel import security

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


def _agent(args) -> int:
    from swarm_emulator.agent import robot
    from swarm_emulator.netmodel import security

    cfg = config_mod.load(args.config)
    return robot.main(cfg, args.id, _run_id(args.run), [_endpoint(e) for e in args.connect],
                      auth=_credentials(args.credentials, security.robot_user(args.id)),
                      # "auto" is resolved by swarm run, which writes its choice into the run's
                      # config.toml; a robot started by hand relays only when told to
                      relay=args.relay or cfg.network.transport == "relay",
                      ready=getattr(args, "ready", None))  # set by experiments/forkserver.py


def _relay(args) -> int:
    from swarm_emulator.agent.robot import PHASE_SLOTS
    from swarm_emulator.netmodel import relay, security

    cfg = config_mod.load(args.config)
    k, sep, of = args.share.partition("/")
    if not (sep and k.isdigit() and of.isdigit() and int(k) < int(of)):
        raise config_mod.ConfigError(f"--share {args.share!r}: expected K/OF with 0 <= K < OF, e.g. 0/1")
    auth = _credentials(args.credentials, security.relay_user(int(k)))
    return relay.main(cfg.network, cfg.swarm.n_robots, cfg.swarm.seed, cfg.control.rate_hz, PHASE_SLOTS,
                      _run_id(args.run), [_endpoint(e) for e in args.connect], (int(k), int(of)),
                      cfg.run.watchdog_s, cfg.run.startup_timeout_s, cfg.run.connect_timeout_s, auth=auth)


def _supervisor(args) -> int:
    from swarm_emulator.netmodel import security
    from swarm_emulator.supervisor import supervisor

    cfg = config_mod.load(args.config)
    auth = _credentials(args.credentials, security.SUPERVISOR)
    # may exist: the runner creates it and puts config.toml there, which the robots are reading
    run_dir = Path(args.out) if args.out else new_run_dir(None, "run")
    run_dir.mkdir(parents=True, exist_ok=True)
    if not (run_dir / "config.toml").exists():
        config_mod.save(cfg, run_dir / "config.toml")
    return supervisor.main(cfg, _run_id(args.run), [_endpoint(e) for e in args.connect], run_dir,
                           args.launched_at, auth=auth)


def _run_id(text: str) -> str:
    from swarm_emulator.netmodel import session

    try:
        session.Keys(text)
    except ValueError as exc:
        raise config_mod.ConfigError(f"--run: {exc}") from None
    return text


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="swarm",
        description="Multi-robot deployment (H_alpha of Schwager, Slotine, Rus) over emulated messaging.")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("sim", help="the fast backend: every robot's logic and network model in one "
                                   "process, on a simulated clock")
    _add_config_args(p)
    p.set_defaults(func=_sim)

    p = sub.add_parser("run", help="the emulator: a router, a supervisor and one process per robot")
    _add_config_args(p)
    p.add_argument("--connect", metavar="ENDPOINT",
                   help="use this running router (e.g. tcp/10.0.0.5:7447) instead of starting one")
    p.add_argument("--routers", type=int, default=1, metavar="K",
                   help="start K meshed routers and spread the robots over them, as on K hosts "
                        "(default: 1)")
    p.add_argument("--secure", action="store_true",
                   help="start the routers with fresh per-run credentials, an ACL and certificates "
                        "(in RUN_DIR/secrets, mode 0600): only this run's processes may speak, "
                        "and routers mesh over mutual TLS")
    p.add_argument("--relay", action="store_true",
                   help="a relay per router runs its robots' network models and puts each robot "
                        "only its neighbours (network.transport = \"relay\"; the default "
                        "\"auto\" relays from 30 robots)")
    p.add_argument("--cluster", metavar="ADDRESS",
                   help="spread the robots over the workers of the Dask cluster whose scheduler is at "
                        "ADDRESS (e.g. tcp://10.0.0.5:8786): robot i on worker i %% W (sorted by "
                        "address), a router (and relay) per worker, the supervisor and run directory "
                        "here; needs pip install \"swarm-emulator[cluster]\"")
    p.set_defaults(func=_run)

    p = sub.add_parser(
        "check-law", help="test a control law against the promises a run relies on (no processes)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Build the law as a run would (control.law = LAW, with the scenario's "
                    "control.params),\ncall it on views drawn from a fixed seed and print one "
                    "PASS or FAIL line per property:",
        epilog="""properties:
  usable-*         a control the robot accepts (finite u of shape (2,), a distance or NaN
                   residual), without raising: alone, with 1 and 12 neighbours, with a
                   neighbour on its own position, with two neighbours on one point
  deterministic    the same view twice, and to a freshly built law, gives the same control
  order-invariant  the neighbours listed in another order give the same control
  speed-limit      the integrated step stays within max_speed * dt and inside Q
  descends-cost    with a cost(positions, grid) method: u points down its gradient
                   (finite differences, full-knowledge layouts); skipped without one

exit status: 0 if every property passes, 1 if one fails, 2 if the law cannot be built.
examples:
  swarm check-law voronoi
  swarm check-law mypackage.laws:Flock my_scenario.toml --set control.params.gain=2""")
    p.add_argument("law", metavar="LAW",
                   help="a built-in law (mixing, voronoi, potential) or the path of a law class, "
                        "package.module:Name (imported with the working directory on the path); "
                        "it is control.law, whatever the scenario or --set say")
    _add_config_args(p, out=False, example="control.params.gain=2")
    p.set_defaults(func=_check_law)

    p = sub.add_parser("sweep", help="a grid of scenarios x seeds, one run each, results.csv and figures")
    p.add_argument("sweep", help="sweep TOML, or a built-in study: topology, failures, remark3")
    p.add_argument("--backend", choices=("sim", "emulator"), default="sim",
                   help="sim: the simulated clock (fast); emulator: one process per robot (default: sim)")
    p.add_argument("--jobs", type=int, help="runs at once (default: one per core for sim; for the emulator "
                   "as many as keep 12 processes per core, e.g. 2 runs of 10 robots on 2 cores)")
    p.add_argument("--out", help="sweep directory (default: sweeps/<name>-<backend>-<time>)")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted sweep in --out: keep its rows, redo the rest")
    p.add_argument("--overwrite", action="store_true",
                   help="replace --out if it holds a sweep (its rows and runs are deleted)")
    p.add_argument("--cluster", metavar="ADDRESS",
                   help="run each (cell, seed) as a task on the Dask cluster whose scheduler is at "
                        "ADDRESS, e.g. tcp://10.0.0.5:8786 (needs swarm-emulator[cluster]; emulator "
                        "workers need --resources \"robots=N\", N = 12 x their cores); results.csv "
                        "and runs/ are written here")
    p.add_argument("--keep-remote", nargs="?", const="~/swarm-sweeps", metavar="DIR",
                   help="with --cluster: leave each run directory on its worker under DIR "
                        "(default: %(const)s on the worker), results.csv naming host and path")
    p.set_defaults(func=_sweep)

    p = sub.add_parser("reproduce", help="the paper's figures 5-7 in its layout")
    p.add_argument("figure", choices=("fig5", "fig6", "fig7", "all"))
    p.add_argument("--backend", choices=("sim", "emulator"), default="sim")
    p.add_argument("--out", help="directory to create (default: runs/reproduce-<figure>-<time>-<id>)")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it holds figures of ours")
    p.set_defaults(func=_reproduce)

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

    p = sub.add_parser("relay", help="run the network model of a router's robots and put each "
                                     "robot what reaches it (swarm run --relay starts one "
                                     "per router)")
    p.add_argument("--run", required=True, help="run id: the key namespace shared by one run's processes")
    p.add_argument("--connect", action="append", required=True, metavar="ENDPOINT",
                   help="router endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--config", required=True, help="the run's resolved config.toml")
    p.add_argument("--share", default="0/1", metavar="K/OF",
                   help="serve only robots with id %% OF == K, those of router K of OF "
                        "(default: %(default)s, every robot)")
    p.add_argument("--credentials", metavar="FILE",
                   help="log in to a secured router with this file (relay-K.cred from the "
                        "router's --secure-dir)")
    p.set_defaults(func=_relay)

    for name, help_text in (("agent", "one robot process"), ("supervisor", "the supervisor process")):
        p = sub.add_parser(name, help=help_text)
        if name == "agent":
            p.add_argument("--id", type=int, required=True, help="robot id, 0 .. swarm.n_robots - 1")
            p.add_argument("--relay", action="store_true",
                           help="take the other robots' poses from the run's relay, which "
                                "decides this robot's network")
        p.add_argument("--run", required=True, help="run id: the key namespace shared by one run's processes")
        p.add_argument("--connect", action="append", required=True, metavar="ENDPOINT",
                       help="router endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)")
        p.add_argument("--config", required=True, help="the run's resolved config.toml")
        p.add_argument("--credentials", metavar="FILE",
                       help="log in to a secured router with this file's one line user:password "
                            f"(mode 0600; {'robot-<id>' if name == 'agent' else 'supervisor'}.cred "
                            "from the router's --secure-dir)")
        if name == "supervisor":
            p.add_argument("--out", help="run directory (created if missing)")
            p.add_argument("--launched-at", type=float, metavar="UNIX_TIME",
                           help="when the run was launched, for the summary's startup_s "
                                "(default: when this process started; the runner passes its own)")
        p.set_defaults(func=_agent if name == "agent" else _supervisor)
    return parser


def main(argv: list[str] | None = None) -> int:
    return dispatch(build_parser().parse_args(argv))


def dispatch(args: argparse.Namespace) -> int:
    """Run the parsed command (a fork server's robot enters here, experiments/forkserver.py)."""
    try:
        return args.func(args)
    except config_mod.ConfigError as exc:
        print(f"swarm {args.command}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:  # a full disk, a file-size limit: records.WriteError names the file
        print(f"swarm {args.command}: {exc}", file=sys.stderr)
        return EXIT_RUN_FAILED


if __name__ == "__main__":
    sys.exit(main())
