"""The run directory's figures, drawn from its files alone (so any run, sim or emulated, can be
redrawn): ``trajectories.png`` in the style of the paper's figures 5-7 and ``cost.png``."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # no screen on the machines this runs on
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from swarm_emulator.agent.control import voronoi_cells  # noqa: E402
from swarm_emulator.agent.density import Grid, density_from_config  # noqa: E402
from swarm_emulator.experiments import config as config_mod  # noqa: E402
from swarm_emulator.supervisor.records import read_events, read_metrics, read_trajectories  # noqa: E402


def draw(run_dir: Path) -> None:
    run_dir = Path(run_dir)
    cfg = config_mod.load(run_dir / "config.toml")
    _trajectories(run_dir, cfg)
    _cost(run_dir, cfg)


def _trajectories(run_dir: Path, cfg) -> None:
    traj = read_trajectories(run_dir / "trajectories.csv")
    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    if cfg.environment.density != "uniform":
        grid = Grid(100, density_from_config(cfg.environment))
        n = grid.resolution
        order = np.lexsort((grid.points[:, 0], grid.points[:, 1]))
        phi = grid.weights[order].reshape(n, n) * n * n
        xs = (np.arange(n) + 0.5) / n
        ax.contour(xs, xs, phi, levels=8, colors="0.75", linewidths=0.7)
    if cfg.environment.density == "gaussians":
        c = np.array([g.center for g in cfg.environment.gaussians])
        ax.plot(c[:, 0], c[:, 1], "x", color="red", ms=9, mew=2, label="Gaussian centres")
    dead = {e["robot"] for e in read_events(run_dir / "events.jsonl")
            if e["event"] == "failure_injected" and e.get("mode") in ("crash", "stop")}
    survivors = [v[-1, 1:] for i, v in traj.items() if i not in dead]
    if survivors:  # the tessellation of the final configuration, as in the paper's figures
        for cell in voronoi_cells(np.array(survivors)):
            if len(cell) >= 3:
                closed = np.vstack([cell, cell[:1]])
                ax.plot(closed[:, 0], closed[:, 1], color="0.45", lw=0.8)
    for i, v in traj.items():
        ax.plot(v[:, 1], v[:, 2], lw=1.0, color="C0", alpha=0.8)
        ax.plot(v[0, 1], v[0, 2], "o", ms=3, color="C0", alpha=0.5)
        ax.plot(v[-1, 1], v[-1, 2], "x" if i in dead else "o", ms=7, color="k" if i in dead else "C3")
    ax.set(xlim=(0, 1), ylim=(0, 1), aspect="equal", xlabel="x", ylabel="y")
    law = cfg.control.law
    alpha = "" if law == "potential" else f", alpha = {cfg.alpha:g}"
    ax.set_title(f"{len(traj)} robots, {law}{alpha}")
    fig.tight_layout()
    fig.savefig(run_dir / "trajectories.png", dpi=120)
    plt.close(fig)


def _cost(run_dir: Path, cfg) -> None:
    m = read_metrics(run_dir / "metrics.csv")
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(m["t"], m["H_alpha"], color="C0")
    for e in read_events(run_dir / "events.jsonl"):
        if e["event"] == "failure_injected":
            ax.axvline(e["t"], color="C3", lw=0.8, ls="--")
    ax.set(xlabel="t [s]", ylabel="H" if cfg.control.law == "potential" else "H_alpha",
           title="cost over time (dashed: failures injected)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(run_dir / "cost.png", dpi=120)
    plt.close(fig)
