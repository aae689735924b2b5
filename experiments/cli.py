"""The ``swarm`` command line. Parsing lives here; each subcommand calls one ``main``-style
function, and every expected failure (bad config, an existing --out, a process that died, a
full disk) is one line on stderr and a non-zero exit status.

The commands a user types (sim, run, check-law, sweep, reproduce) are here; the run's own
processes (router, relay, agent, supervisor) are ``run.processes``'s, added to the same parser.
Each command imports what it needs when it runs, for start-up: ``swarm sim`` never loads
zenoh, nor any command Dask unless ``--cluster`` is given.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path

from swarm_emulator.experiments import config as config_mod
from swarm_emulator.experiments.run import processes
from swarm_emulator.experiments.run.directory import new_run_dir, replace_dir
# every swarm command's exit statuses, its own and the processes' alike
from swarm_emulator.experiments.run.processes import EXIT_BAD_INPUT, EXIT_RUN_FAILED, endpoint  # noqa: F401
from swarm_emulator.supervisor import fidelity
from swarm_emulator.supervisor.records import WriteError, outcome

EXIT_INTERRUPTED = 130
EXIT_CHECK_FAILED = 1  # swarm check-law: some property failed


def _draw(figures, run_dir: Path) -> None:
    """The run's figures; a full disk is one line naming the directory (matplotlib's error
    does not name the file)."""
    try:
        figures.draw(run_dir)
    except OSError as exc:
        raise WriteError(f"{run_dir}: cannot write its figures ({exc.strerror or exc}); "
                         "the run's records are kept") from None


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


def _view(args, who: str) -> str | None:
    """``--view``'s gRPC URL, before the run starts: a URL the viewer at which answers, a
    viewer started here (``--view`` alone), or None. A URL that does not parse is a
    ConfigError naming --view; a viewer that does not answer, a warning line."""
    if args.view is None:
        return None
    from swarm_emulator.supervisor import view  # start-up: only for --view

    try:
        return view.resolve(args.view, who)
    except view.ViewError as exc:
        raise config_mod.ConfigError(str(exc)) from None


def _check_view_url(url: str) -> None:
    from swarm_emulator.supervisor import view  # start-up: only for --view

    try:
        view.check_url(url)
    except view.ViewError as exc:
        raise config_mod.ConfigError(str(exc)) from None


def _view_lost(summary: dict, who: str) -> None:
    """The warning line of a viewer that did not get the whole stream."""
    if summary.get("view_lost"):
        print(f"{who}: --view {summary['view']}: {summary['view_lost']}; the run went on, and "
              "recording.rrd has all of it", file=sys.stderr)


def _add_view_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--view", nargs="?", const="", metavar="URL",
                   help="watch the run live in rerun: alone, open rerun's viewer here (its web "
                        "viewer on 127.0.0.1 where there is no display); with URL, stream to the "
                        "viewer already running there, rerun+http://HOST:PORT/proxy. "
                        "recording.rrd is written as ever; a viewer gone or silent costs the run "
                        "a warning line")


def _sim(args) -> int:
    from swarm_emulator.experiments.run import sim  # start-up: as each command's imports
    from swarm_emulator.experiments.studies import figures  # start-up: loads matplotlib

    cfg = config_mod.load(_scenario(args.config), args.overrides)
    view = _view(args, "swarm sim")
    run_dir = new_run_dir(args.out, "sim", args.overwrite)
    start = time.perf_counter()
    summary = sim.simulate(cfg, run_dir, view=view)
    wall = time.perf_counter() - start
    _view_lost(summary, "swarm sim")
    _draw(figures, run_dir)
    print(f"{run_dir}: {outcome(summary)}; {len(summary['alive'])}/{summary['n_robots']} alive; "
          f"{_messages(summary)}; {summary['steps']} steps in {wall:.2f} s")
    return 0


def _check_law(args) -> int:
    from swarm_emulator.agent import conformance  # start-up: as each command's imports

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
    cfg = config_mod.load(_scenario(args.config), args.overrides)
    if args.connect:
        endpoint(args.connect)
        if args.secure:
            raise config_mod.ConfigError("--secure starts its own router with fresh secrets; with "
                                         "--connect, start that router with --secure-dir instead")
    if args.routers < 1 or (args.connect and args.routers != 1):
        raise config_mod.ConfigError(f"--routers {args.routers}: must be >= 1, and 1 with --connect")
    client = None
    if args.cluster is not None:
        from swarm_emulator.experiments.cluster import connection  # start-up: only for --cluster

        connection.check_address(args.cluster)
        for given, flag in ((args.connect, "--connect"), (args.routers != 1, "--routers")):
            if given:
                raise config_mod.ConfigError(f"--cluster with {flag}: a run on a cluster starts a router "
                                             "per worker and one here")
        # before a viewer or the run directory is made: no extra, no answer or a TLS
        # certificate refused is one line
        client = connection.connect(args.cluster, cfg.run.connect_timeout_s)
    try:
        return _run_on(args, cfg, client)
    finally:
        if client is not None:
            client.close()


def _run_on(args, cfg: config_mod.Config, client) -> int:
    """``swarm run`` once its options are checked and its cluster, if any, connected."""
    from swarm_emulator.experiments.run import capacity, runner  # start-up: as each command's imports
    from swarm_emulator.experiments.studies import figures  # start-up: loads matplotlib

    view = _view(args, "swarm run")
    run_dir = new_run_dir(args.out, "run", args.overwrite)
    cfg, relay = runner.transport(cfg, True if args.relay else None)
    # the estimate is of this machine's cores: on a cluster the robots run elsewhere
    if args.cluster is None and (too_much := capacity.warning(cfg, relay)) is not None:
        print(f"swarm run: {too_much}", file=sys.stderr)
    print(f"swarm run: {cfg.swarm.n_robots} robots, {cfg.control.law}"
          f"{f' alpha = {cfg.alpha:g}' if cfg.control.law in ('mixing', 'voronoi', 'estimator') else ''}, "
          f"{cfg.network.transport} transport"
          f"{f' on the workers of {args.cluster}' if args.cluster else ''}; run directory {run_dir}",
          file=sys.stderr)

    _interrupt_on_signals()
    try:
        if args.cluster is not None:
            from swarm_emulator.experiments.cluster import swarm  # start-up: only for --cluster

            summary = swarm.run(cfg, run_dir, client, progress=runner.Progress(), relay=relay,
                                view=view, secure=args.secure)
        else:
            summary = runner.run(cfg, run_dir, connect=args.connect, progress=runner.Progress(),
                                 routers=args.routers, secure=args.secure, relay=relay, view=view)
    except runner.RunError as exc:
        print(f"swarm run: {exc}", file=sys.stderr)
        return EXIT_RUN_FAILED
    except KeyboardInterrupt:
        print("swarm run: interrupted; all processes of the run were stopped", file=sys.stderr)
        return EXIT_INTERRUPTED
    _view_lost(summary, "swarm run")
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
    from swarm_emulator.experiments.studies import sweep  # start-up: as each command's imports

    spec = sweep.load_sweep(sweep.sweep_path(args.sweep))
    if args.jobs is not None and args.jobs < 1:
        raise config_mod.ConfigError(f"--jobs {args.jobs}: must be >= 1")
    if args.cluster and args.jobs is not None:
        raise config_mod.ConfigError("--jobs: not with --cluster (there the workers' threads and "
                                     "robots resources decide how many run at once)")
    if args.keep_remote is not None and not args.cluster:
        raise config_mod.ConfigError("--keep-remote: only with --cluster (a local sweep's run "
                                     "directories are in --out already)")
    if args.view is not None and (args.cluster or len(sweep.expand(spec)) != 1):
        raise config_mod.ConfigError(f"--view: watches a sweep of one run (one cell, one seed) on "
                                     f"this host; this one has {len(sweep.expand(spec))}"
                                     f"{' and --cluster' if args.cluster else ''}")
    if args.view:  # its syntax now, before a cluster is asked; the viewer once --out is settled
        _check_view_url(args.view)
    client = None
    if args.cluster:  # before --overwrite deletes anything: the scheduler must answer first
        from swarm_emulator.experiments.cluster import connection  # start-up: only for --cluster

        client = connection.connect(args.cluster)
    try:
        return _sweep_on(args, spec, client)
    finally:
        if client is not None:
            client.close()


def _sweep_on(args, spec, client) -> int:
    """``swarm sweep`` once its file is read and its cluster, if any, connected."""
    from tqdm import tqdm  # start-up: as each command's imports

    from swarm_emulator.experiments.studies import figures, sweep  # start-up: loads matplotlib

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
    if client is not None:
        from swarm_emulator.experiments.cluster import connection, sweep as on_cluster  # start-up: --cluster

        where = f"on the cluster at {args.cluster} ({connection.describe(client)})"
    else:
        jobs = args.jobs or sweep.default_jobs(args.backend, sweep.largest_swarm(spec))
        where = f"{jobs} at once"
    view = _view(args, "swarm sweep")
    print(f"swarm sweep: {len(cells)} runs ({len(cells) // len(spec.seeds)} cells x "
          f"{len(spec.seeds)} seeds) on the {args.backend} backend, {where}; {out}",
          file=sys.stderr)
    _interrupt_on_signals()
    start = time.perf_counter()
    with tqdm(total=len(cells), initial=min(done, len(cells)), unit="run", file=sys.stderr) as bar:
        def status(running: int, failed: int) -> None:
            bar.set_postfix_str(f"running {running}, failed {failed}")

        executor = sweep.Local(jobs, view) if client is None else \
            on_cluster.Cluster(client, args.keep_remote, status)
        try:
            rows = sweep.run_sweep(spec, out, args.backend, executor, args.resume,
                                   progress=lambda row: bar.update())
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
    from swarm_emulator.experiments.studies import reproduce  # start-up: as each command's imports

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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="swarm",
        description="Multi-robot deployment (H_alpha of Schwager, Slotine, Rus) over emulated messaging.")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("sim", help="the fast backend: every robot's logic and network model in one "
                                   "process, on a simulated clock")
    _add_config_args(p)
    _add_view_arg(p)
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
                        "and routers mesh over mutual TLS (with --cluster each worker is sent "
                        "only its own processes' part, over Dask's connection)")
    p.add_argument("--relay", action="store_true",
                   help="a relay per router runs its robots' network models and puts each robot "
                        "only its neighbours (network.transport = \"relay\"; the default "
                        "\"auto\" relays from 30 robots)")
    p.add_argument("--cluster", metavar="ADDRESS",
                   help="spread the robots over the workers of the Dask cluster whose scheduler is at "
                        "ADDRESS (e.g. tcp://10.0.0.5:8786): robot i on worker i %% W (sorted by "
                        "address), a router (and relay) per worker, the supervisor and run directory "
                        "here; needs pip install \"swarm-emulator[cluster]\"")
    _add_view_arg(p)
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
  message-round-trip  with a message(view) method: what it says survives the wire as sent
                   (lists arrive as tuples, maps read-only), within network.max_message_bytes
  report-finite    with a report(view) method: finite numbers under the names in reports
  descends-cost    with a cost(positions, grid) method: u points down its gradient
                   (finite differences, full-knowledge layouts); skipped without one

exit status: 0 if every property passes, 1 if one fails, 2 if the law cannot be built.
examples:
  swarm check-law voronoi
  swarm check-law mypackage.laws:Flock my_scenario.toml --set control.params.gain=2""")
    p.add_argument("law", metavar="LAW",
                   help="a built-in law (mixing, voronoi, potential, estimator) or the path of a law class, "
                        "package.module:Name (imported with the working directory on the path); "
                        "it is control.law, whatever the scenario or --set say")
    _add_config_args(p, out=False, example="control.params.gain=2")
    p.set_defaults(func=_check_law)

    p = sub.add_parser("sweep", help="a grid of scenarios x seeds, one run each, results.csv and figures")
    p.add_argument("sweep", help="sweep TOML, or a built-in study: topology, failures, remark3, estimator, adaptive")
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
    _add_view_arg(p)
    p.set_defaults(func=_sweep)

    p = sub.add_parser("reproduce", help="the paper's figures 5-7 in its layout")
    p.add_argument("figure", choices=("fig5", "fig6", "fig7", "all"))
    p.add_argument("--backend", choices=("sim", "emulator"), default="sim")
    p.add_argument("--out", help="directory to create (default: runs/reproduce-<figure>-<time>-<id>)")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it holds figures of ours")
    p.set_defaults(func=_reproduce)

    processes.add_commands(sub)  # router, relay, agent, supervisor: the run's own processes
    return parser


def main(argv: list[str] | None = None) -> int:
    return processes.dispatch(build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
