"""The ``swarm`` command line. Parsing lives here; each subcommand calls one ``main``-style
function, and every expected failure (bad config, a process that died) is one line on stderr
and a non-zero exit status."""

from __future__ import annotations

import argparse
import sys
import time
import uuid
from pathlib import Path

from experiments import config as config_mod

EXIT_BAD_INPUT = 2
EXIT_RUN_FAILED = 1


def new_run_dir(out: str | None, kind: str) -> Path:
    """The run directory: ``--out`` (must be new or empty) or ``runs/<kind>-<time>-<id>``."""
    if out is None:
        path = Path("runs") / f"{kind}-{time.strftime('%Y%m%d-%H%M%S')}-{uuid.uuid4().hex[:6]}"
    else:
        path = Path(out)
        if path.exists() and (not path.is_dir() or any(path.iterdir())):
            raise config_mod.ConfigError(f"--out {path}: exists and is not an empty directory")
    path.mkdir(parents=True, exist_ok=True)
    return path


def _add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", nargs="?", help="scenario TOML (default: the built-in figure-5 scenario)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key, e.g. --set network.loss=0.3 (repeatable)")
    p.add_argument("--out", help="run directory to create (default: runs/<kind>-<time>-<id>)")


def _sim(args) -> int:
    from experiments import figures, sim

    cfg = config_mod.load(args.config, args.overrides)
    run_dir = new_run_dir(args.out, "sim")
    summary = sim.simulate(cfg, run_dir)
    figures.draw(run_dir)
    state = f"converged at t = {summary['t_converged']:.1f} s" if summary["converged"] else \
        f"not converged by t = {summary['t_end']:.1f} s"
    print(f"{run_dir}: {state}; H {summary['H_initial']:.6g} -> {summary['H_final']:.6g}; "
          f"{summary['steps']} steps in {summary['wall_time_s']:.2f} s")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="swarm",
        description="Multi-robot deployment (H_alpha of Schwager, Slotine, Rus) over emulated messaging.")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("sim", help="reference simulation: all robots in one process, no messaging")
    _add_config_args(p)
    p.set_defaults(func=_sim)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except config_mod.ConfigError as exc:
        print(f"swarm {args.command}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
