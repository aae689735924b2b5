"""The CLI's refusals of an existing output directory, and --overwrite (which deletes only what
swarm wrote)."""

from pathlib import Path

import pytest

from swarm_emulator.experiments import cli
from swarm_emulator.supervisor.records import read_summary

TINY = ["--set", "swarm.n_robots=2", "--set", "run.duration_s=1", "--set", "environment.resolution=20"]


def swarm(capsys, *args) -> tuple[int, list[str]]:
    """``swarm ARGS`` in this process: exit status and stderr's lines."""
    status = cli.main(list(args))
    return status, capsys.readouterr().err.strip().splitlines()


def a_run(path: Path) -> Path:
    """A directory that holds a finished run (what swarm writes at its top), plus a stale file."""
    path.mkdir(parents=True)
    (path / "config.toml").write_text("")
    (path / "summary.json").write_text("{}")
    (path / "stale.txt").write_text("from an older run")
    return path


@pytest.mark.parametrize("command", [["sim"], ["run"], ["reproduce", "fig7"]])
def test_an_existing_run_directory_is_refused_in_one_line_naming_it(tmp_path, capsys, command):
    out = a_run(tmp_path / "old")
    status, err = swarm(capsys, *command, "--out", str(out), *(TINY if command != ["reproduce", "fig7"] else []))
    assert status == cli.EXIT_BAD_INPUT
    assert err == [f"swarm {command[0]}: --out {out}: exists and is not an empty directory "
                   "(--overwrite replaces it)"]
    assert (out / "stale.txt").exists()  # nothing touched


def test_overwrite_replaces_a_run_directory(tmp_path, capsys):
    out = a_run(tmp_path / "old")
    status, err = swarm(capsys, "sim", "--out", str(out), "--overwrite", *TINY)
    assert status == 0, err
    assert not (out / "stale.txt").exists() and read_summary(out)["n_robots"] == 2


def test_overwrite_refuses_a_directory_swarm_did_not_write(tmp_path, capsys, monkeypatch):
    mine = tmp_path / "thesis"
    mine.mkdir()
    (mine / "chapter1.tex").write_text("months of work")
    status, err = swarm(capsys, "sim", "--out", str(mine), "--overwrite", *TINY)
    assert status == cli.EXIT_BAD_INPUT and len(err) == 1 and f"--out {mine}: --overwrite deletes only" in err[0]
    assert (mine / "chapter1.tex").exists()
    run = a_run(tmp_path / "run")  # a run directory, but the one we are working in
    monkeypatch.chdir(run)
    status, err = swarm(capsys, "sim", "--out", ".", "--overwrite", *TINY)
    assert status == cli.EXIT_BAD_INPUT and "holds the working directory" in err[0]
    assert (run / "stale.txt").exists()
    (tmp_path / "file").write_text("")
    status, err = swarm(capsys, "sim", "--out", str(tmp_path / "file"), "--overwrite", *TINY)
    assert err == [f"swarm sim: --out {tmp_path / 'file'}: exists and is not a directory"]


def test_an_existing_sweep_directory_needs_resume_or_overwrite(tmp_path, capsys):
    sweep_file = tmp_path / "s.toml"
    sweep_file.write_text('base = "fig5_min_variance"\nseeds = [0]\n[set]\n"swarm.n_robots" = 2\n'
                          '"run.duration_s" = 1\n"environment.resolution" = 20\n')
    out = tmp_path / "sweep"
    (out / "runs").mkdir(parents=True)
    (out / "results.csv").write_text("cell,seed\n")
    (out / "stale.txt").write_text("")
    status, err = swarm(capsys, "sweep", str(sweep_file), "--out", str(out))
    assert status == cli.EXIT_BAD_INPUT and err == [
        f"swarm sweep: --out {out}: exists and is not empty (use --resume to continue it, "
        "or --overwrite to replace it)"]
    status, err = swarm(capsys, "sweep", str(sweep_file), "--out", str(out), "--resume", "--overwrite")
    assert status == cli.EXIT_BAD_INPUT and len(err) == 1 and "give one of them" in err[0]
    assert (out / "stale.txt").exists()
    status, err = swarm(capsys, "sweep", str(sweep_file), "--out", str(out), "--overwrite", "--jobs", "1")
    assert status == 0, err
    assert not (out / "stale.txt").exists() and (out / "runs" / "cell-0000-seed-0" / "summary.json").exists()
