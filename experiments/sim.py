"""``swarm sim``: the reference simulator. All robots in one process, synchronous steps of
``1 / control.rate_hz`` simulated seconds, the same control law as a robot process, no messaging.

It writes the same run directory as ``swarm run``, so an emulated run can be compared with its
reference. Failures are applied on ground truth: crash and stop remove the robot, freeze keeps it
in place (the others still see it), silent lets it move while the others stop seeing it.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from swarm_emulator.agent import control
from swarm_emulator.agent.density import Grid, density_from_config
from swarm_emulator.experiments import config as config_mod
from swarm_emulator.supervisor.records import Convergence, EventLog, RunRecords, run_summary, write_json


def simulate(cfg: config_mod.Config, run_dir: Path) -> dict:
    """Run the scenario to convergence or ``run.duration_s``; returns the summary it wrote."""
    wall0 = time.perf_counter()
    control.tune_allocator()
    law = control.law_from_config(cfg.control)
    grid = Grid(cfg.environment.resolution, density_from_config(cfg.environment))
    n = cfg.swarm.n_robots
    P = control.initial_positions(n, cfg.swarm.seed, cfg.swarm.initial)
    alive = np.ones(n, bool)
    frozen = np.zeros(n, bool)
    silent = np.zeros(n, bool)
    dt = 1.0 / cfg.control.rate_hz
    pending = sorted(cfg.failures, key=lambda f: f.at_s)
    conv = Convergence(cfg.run.tolerance, cfg.run.settle_s)

    config_mod.save(cfg, run_dir / "config.toml")
    records = RunRecords(run_dir)
    events = EventLog(run_dir / "events.jsonl")

    def sample(t: float, speed: float) -> float:
        ids = [int(i) for i in np.flatnonzero(alive)]
        H = control.cost(P[ids], law, grid)
        seen = {i: [j for j in ids if j != i and not silent[j]] for i in ids}
        cells = control.voronoi_cells(P[ids]) if law.voronoi else None
        records.sample(t, {i: P[i] for i in ids}, H, speed, seen, cells=cells)
        return H

    t, step, speed = 0.0, 0, 0.0
    H = H_initial = sample(0.0, 0.0)
    last_sample = 0.0
    next_sample = 1.0 / cfg.run.metrics_hz
    converged = False
    try:
        while t < cfg.run.duration_s - 1e-9:
            while pending and pending[0].at_s <= t + 1e-9:
                f = pending.pop(0)
                for r in f.robots:
                    events.write("failure_injected", t, robot=r, mode=f.mode)
                    records.recording.log_event(t, f"robot {r}: {f.mode}")
                    if f.mode in ("crash", "stop"):
                        alive[r] = False
                    frozen[r] |= f.mode == "freeze"
                    silent[r] |= f.mode == "silent"
                    events.write("failure_detected", t, robot=r, mode=f.mode, latency_s=0.0,
                                 by="ground truth")
                conv = Convergence(cfg.run.tolerance, cfg.run.settle_s)
            U = _controls(P, alive, silent, law, grid)
            U[frozen] = 0.0
            newP = control.integrate(P, U, dt, law.max_speed)
            speed = float(np.linalg.norm(newP - P, axis=1)[alive].max(initial=0.0)) / dt
            P = np.where(alive[:, None], newP, P)
            step += 1
            t = step * dt
            if t >= next_sample - 1e-9:
                H, last_sample = sample(t, speed), t
                next_sample += 1.0 / cfg.run.metrics_hz
            if conv.update(t, {int(i): P[i] for i in np.flatnonzero(alive)}) and not pending:
                converged = True
                break
        H_final = sample(t, speed) if t > last_sample + 1e-9 else H
        events.write("run_end", t, converged=converged)
    finally:
        records.close()
        events.close()

    summary = run_summary(
        "sim", cfg, H_initial, H_final, conv.t_converged if converged else None, t,
        {int(i): P[i] for i in np.flatnonzero(alive)}, steps=step,
        sent=0, delivered=0, dropped_loss=0, dropped_range=0,
        wall_time_s=time.perf_counter() - wall0)
    write_json(run_dir / "summary.json", summary)
    return summary


def _controls(P, alive, silent, law, grid) -> np.ndarray:
    """Each alive robot's control from the robots it can see (all alive, non-silent others)."""
    U = np.zeros_like(P)
    ids = np.flatnonzero(alive)
    if not silent[ids].any():
        U[ids] = control.all_controls(P[ids], law, grid)
        return U
    for i in ids:
        seen = ids[(ids != i) & ~silent[ids]]
        U[i] = control.robot_control(P[i], P[seen], law, grid).u
    return U
