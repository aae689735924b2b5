"""The run-directory records: event log, metrics tail for the progress line."""


from swarm_emulator.supervisor.records import last_metrics_row
from swarm_emulator.supervisor.records import EventLog, read_events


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
