"""The run-directory records: event log, metrics tail for the progress line, sampled speeds."""

import numpy as np
import pytest

from swarm_emulator.supervisor.records import EventLog, last_metrics_row, read_events


def test_event_log_is_read_while_written(tmp_path):
    path = tmp_path / "events.jsonl"
    log = EventLog(path)
    log.write("failure_injected", 1.0, robot=2, mode="crash")
    with open(path, "a") as fh:
        fh.write('{"event": "failure_det')  # a line another process is half-way through
    assert read_events(path) == [{"event": "failure_injected", "t": 1.0, "robot": 2, "mode": "crash"}]
    log.close()


def test_progress_reads_the_last_complete_metrics_row(tmp_path):
    path = tmp_path / "metrics.csv"
    path.write_text("t,H_alpha,n_alive\r\n")
    assert last_metrics_row(path) is None
    rows = "".join(f"{i},{1.0 / (i + 1)},10\r\n" for i in range(5000))  # far more than the tail read
    path.write_text("t,H_alpha,n_alive\r\n" + rows + "5000,0.0")  # the last row still being written
    assert last_metrics_row(path) == {"t": "4999", "H_alpha": str(1 / 5000), "n_alive": "10"}
    path.write_text("t,H_alpha,n_alive\r\n1,,0\r\n")  # no robot left: no H
    assert last_metrics_row(path)["H_alpha"] == "nan"


def test_speeds_are_measured_over_the_reports_own_times(tmp_path):
    from swarm_emulator.agent.control import Law
    from swarm_emulator.agent.density import Grid, Uniform
    from swarm_emulator.supervisor.records import RunRecords, read_metrics
    from swarm_emulator.supervisor.sampling import Sampler

    records = RunRecords(tmp_path)
    sampler = Sampler(Law("voronoi", float("-inf")), Grid(10, Uniform()), records)
    p = np.array([0.5, 0.5])
    nb = {0: [], 1: []}
    sampler.sample(0.0, {0: p, 1: p + 0.2}, {0: 0.1, 1: 0.1}, nb, {}, stamps={0: 0.0, 1: 0.0})
    # the next sample comes 0.1 s later, but robot 0's report is 0.5 s newer than its last
    # (it was late), and robot 1 sent nothing new
    sampler.sample(0.1, {0: p + [0.1, 0.0], 1: p + 0.2}, {0: 0.1, 1: 0.1}, nb, {},
                   stamps={0: 0.5, 1: 0.0})
    records.close()
    assert read_metrics(tmp_path / "metrics.csv")["max_speed"].tolist() == [0.0, pytest.approx(0.2)]


def test_refusals_sum_over_robots_and_show_by_reason_in_the_summary():
    from swarm_emulator.agent.logic import RobotLogic
    from swarm_emulator.experiments import config as C
    from swarm_emulator.netmodel import wire
    from swarm_emulator.netmodel.link import merge_counters
    from swarm_emulator.supervisor.records import message_fields

    cfg = C.load(None, ["swarm.n_robots=3"])
    robots = [RobotLogic(cfg, i, now=0.0) for i in range(3)]
    robots[0].refuse("pose", wire.Refusal.OUTSIDE_Q)
    robots[1].refuse("pose", wire.Refusal.OUTSIDE_Q)
    robots[1].refuse("cmd", wire.Refusal.VERSION)
    robots[2].hear(wire.Pose(0, 1, 1000.0, (0.5, 0.5)), 0.0)  # from a clock 1000 s away
    supervisor = {"refused_truth_key_mismatch": 2}
    fields = message_fields(merge_counters([*(r.counters() for r in robots), supervisor]))
    zero = {r.value: 0 for r in wire.Refusal}
    assert fields["refused"] == {"pose": {**zero, "outside_q": 2, "clock_gap": 1},
                                 "cmd": {**zero, "version": 1}, "truth": {**zero, "key_mismatch": 2}}
    assert fields["malformed"] == 4  # every refused pose and command, as before
    assert message_fields({})["refused"]["pose"] == zero  # every reason listed, also when none
