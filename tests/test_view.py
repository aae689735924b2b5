"""The live view (--view): a real rerun process, started here with its port and a save file,
receives the stream of ``swarm sim`` and ``swarm run``; a viewer that is gone, silent or stops
answering costs a run a warning line; a --view that does not parse is one line before any
process starts."""

import os
import signal
import socket
import subprocess
import threading
import time
import urllib.request
import warnings

import numpy as np
import pytest

from helpers import swarm_cli, wait_for
from swarm_emulator.experiments import cli
from swarm_emulator.netmodel.session import free_port
from swarm_emulator.supervisor import view

SMALL = ["--set", "swarm.n_robots=3", "--set", "run.duration_s=2", "--set", 'control.law="voronoi"']


def _rerun(save):
    """``rerun --port P --save FILE`` on 127.0.0.1 (rerun 0.41 then hosts a gRPC server and
    saves what it receives, without a viewer), once it answers; its process and URL."""
    port = free_port()
    proc = subprocess.Popen([view.rerun_cli(), "--bind", "127.0.0.1", "--port", str(port), "--save", str(save)],
                            start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    wait_for(lambda: view.unanswered(url, timeout=0.5) is None, 20, "rerun listening")
    return proc, url


def _end(proc):
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


@pytest.fixture(scope="module")
def viewer(tmp_path_factory):
    save = tmp_path_factory.mktemp("viewer") / "received.rrd"
    proc, url = _rerun(save)
    yield url, save
    _end(proc)


def _entities(path, recording_id):
    """Entity path -> number of rows, of one recording in an .rrd file (a file rerun is still
    writing has no footer: read all the same)."""
    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reader = RrdReader(path)
        stores = [s for s in reader.recordings() if s.recording_id == recording_id]
        if not stores:
            return {}
        counts: dict[str, int] = {}
        for c in reader.stream(store=stores[0]).to_chunks():
            counts[c.entity_path] = counts.get(c.entity_path, 0) + c.num_rows
    return counts


def _received_whole(save, run_dir):
    """Wait until the viewer's file holds the run's recording as recording.rrd does: the same
    entities, as many rows of each (robots, cells, links, trails, H_alpha); returns them."""
    local = _entities(run_dir / "recording.rrd", run_dir.name)
    got = {}

    def whole():
        got.update(_entities(save, run_dir.name))
        return got == local

    wait_for(whole, 20, f"the viewer to hold {local}, it has {got}")
    assert {"/world/robots", "/metrics/H_alpha", "/world/voronoi", "/world/trails"} <= set(local)
    return got


def test_swarm_sim_streams_its_recording_to_a_running_viewer(viewer, tmp_path, capsys):
    url, save = viewer
    assert cli.main(["sim", *SMALL, "--out", str(tmp_path / "sim"), "--view", url]) == 0
    assert "--view" not in capsys.readouterr().err  # no warning
    _received_whole(save, tmp_path / "sim")


def test_swarm_sweep_of_one_run_streams_it_and_of_more_refuses_view(viewer, tmp_path, capsys):
    url, save = viewer
    one = tmp_path / "one.toml"
    one.write_text('base = "fig5_voronoi"\nseeds = [0]\n[set]\n"swarm.n_robots" = 3\n"run.duration_s" = 2\n')
    assert cli.main(["sweep", str(one), "--out", str(tmp_path / "sweep"), "--view", url]) == 0
    assert "--view" not in capsys.readouterr().err
    _received_whole(save, tmp_path / "sweep" / "runs" / "cell-0000-seed-0")
    two = tmp_path / "two.toml"
    two.write_text('base = "fig5_voronoi"\nseeds = [0, 1]\n')
    assert cli.main(["sweep", str(two), "--out", str(tmp_path / "two"), "--view", url]) == 2
    assert capsys.readouterr().err.strip() == ("swarm sweep: --view: watches a sweep of one run (one cell, "
                                               "one seed) on this host; this one has 2")


def test_api_simulate_streams_to_a_viewer_and_refuses_a_url_that_does_not_parse(viewer, tmp_path):
    from swarm_emulator.experiments import api

    url, save = viewer  # the viewer's file holds every test's recording, by its run directory's name
    with api.simulate("fig5_voronoi", {"swarm.n_robots": 3, "run.duration_s": 2}, tmp_path / "api-sim",
                      view=url) as run:
        _received_whole(save, run.run_dir)
    for call in (api.simulate, api.emulate):
        with pytest.raises(ValueError, match=r"^view 'http://127.0.0.1:9876/proxy': expected rerun's gRPC URL"):
            call(None, None, tmp_path / call.__name__, view="http://127.0.0.1:9876/proxy")
        assert not (tmp_path / call.__name__).exists()


@pytest.mark.integration
def test_swarm_run_streams_its_recording_to_a_running_viewer(viewer, tmp_path):
    url, save = viewer
    r = subprocess.run(swarm_cli("run", *SMALL, "--out", str(tmp_path / "run"), "--view", url),
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "--view" not in r.stderr
    got = _received_whole(save, tmp_path / "run")
    assert got["/metrics/H_alpha"] > 3


def _mute_listener():
    """A port that accepts connections and never answers on them."""
    srv = socket.create_server(("127.0.0.1", 0))
    held = []
    threading.Thread(target=lambda: [held.append(srv.accept()) for _ in iter(int, 1)], daemon=True).start()
    return srv, f"rerun+http://127.0.0.1:{srv.getsockname()[1]}/proxy"


def test_a_viewer_that_is_not_there_or_never_answers_costs_a_sim_a_warning_line(tmp_path, capsys):
    srv, mute = _mute_listener()
    nobody = f"rerun+http://127.0.0.1:{free_port()}/proxy"
    for k, url in enumerate((mute, nobody)):
        out = tmp_path / f"sim{k}"
        assert cli.main(["sim", *SMALL, "--out", str(out), "--view", url]) == 0
        err = capsys.readouterr().err
        assert f"--view {url}: no viewer answers there" in err and "the run goes on" in err
        assert _entities(out / "recording.rrd", out.name)["/metrics/H_alpha"] > 3
    srv.close()


def test_a_viewer_that_stops_answering_midway_costs_the_recording_nothing(tmp_path):
    """A viewer frozen mid-run (it holds the connection, and answers nothing): rerun's client
    would wait for it forever at the end; the recording gives up on it within VIEW_CLOSE_S,
    says so, and recording.rrd has every sample."""
    from swarm_emulator.supervisor.records import VIEW_CLOSE_S, Recording

    proc, url = _rerun(tmp_path / "received.rrd")
    try:
        rec = Recording(tmp_path / "recording.rrd", "frozen", view=url)
        rng = np.random.default_rng(0)
        positions = {i: p for i, p in enumerate(rng.random((2000, 2)))}
        rec.log_state(0.0, positions, H=1.0)
        rec._view.flush(timeout_sec=10)  # the viewer took the start
        os.killpg(proc.pid, signal.SIGSTOP)
        for k in range(1, 400):  # 12 MB of positions the frozen viewer does not take
            rec.log_state(0.1 * k, {i: p for i, p in enumerate(rng.random((2000, 2)))}, H=1.0 / k)
        start = time.monotonic()
        rec.close()
        assert time.monotonic() - start < VIEW_CLOSE_S + 3
        assert rec.view_lost.startswith("the viewer did not take the end of the stream")
        assert _entities(tmp_path / "recording.rrd", "frozen")["/metrics/H_alpha"] == 400
    finally:
        _end(proc)


def test_a_view_url_that_does_not_parse_is_one_line_before_anything_starts(tmp_path, capsys):
    for command in ("sim", "run"):
        out = tmp_path / command
        assert cli.main([command, "--out", str(out), "--view", "http://127.0.0.1:9876/proxy"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err == [f"swarm {command}: --view 'http://127.0.0.1:9876/proxy': expected rerun's gRPC URL, "
                       "rerun+http://HOST:PORT/proxy (or rerun+https://), e.g. rerun+http://127.0.0.1:9876/proxy"]
        assert not out.exists()
    for bad in ("rerun+http://host/proxy", "rerun+http://:9876/proxy", "rerun+http://h:9876/"):
        with pytest.raises(view.ViewError, match="--view"):
            view.check_url(bad)


def test_run_view_without_a_display_serves_rerun_s_web_viewer_on_loopback(tmp_path, monkeypatch):
    from swarm_emulator.experiments import api

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    run = api.simulate(None, {"swarm.n_robots": 3, "run.duration_s": 1}, out=tmp_path / "run")
    shown = run.view()
    try:
        assert shown.web.startswith("http://127.0.0.1:") and "rerun%2Bhttp" in shown.web
        with urllib.request.urlopen(shown.web, timeout=10) as page:
            assert page.status == 200
        assert view.unanswered(shown.url) is None
    finally:
        os.killpg(shown.pid, signal.SIGKILL)
