"""The run-directory records: convergence rule, event log, metrics tail for the progress line."""

import numpy as np

from swarm_emulator.supervisor.records import last_metrics_row
from swarm_emulator.supervisor.records import Convergence, EventLog, read_events


def test_convergence_needs_a_whole_settle_window_below_tolerance():
    conv = Convergence(tolerance=0.01, settle_s=1.0)
    p = np.array([0.5, 0.5])
    assert not conv.update(0.0, {0: p})
    assert not conv.update(0.5, {0: p + 0.001})  # slow, but the window is not full yet
    assert conv.update(1.0, {0: p + 0.002}) and conv.t_converged == 1.0  # 0.002 / 1 s < 0.01
    assert not conv.update(1.5, {0: p + 0.1})  # moving again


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
