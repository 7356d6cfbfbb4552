"""Issue 8, item 1 (and 4, 7): no command deletes or overwrites what it did not write.

Output folders go through :class:`hydraulic_ftc.outputs.OutputFolder`: refused when not
empty and not a previous result of the same command, checked before the run, locked
against a concurrent run, own files replaced atomically, stale own files removed.
"""

from __future__ import annotations

import json

import pytest

from hydraulic_ftc.errors import ConfigError
from hydraulic_ftc.outputs import MANIFEST, OutputFolder, write_files
from issue8_helpers import refused, run


def _leftovers(folder):
    """Temporary folders and lock files a run left behind."""
    return sorted(p.name for p in folder.iterdir()
                  if p.name.startswith(".tmp-") or p.name.endswith(".hftc-lock"))


def test_campaign_does_not_delete_a_folder_it_did_not_write(tmp_path):
    # the issue's reproduction: P/keep vanished (shutil.rmtree of --out)
    p = tmp_path / "P"
    p.mkdir()
    (p / "keep").write_text("x")
    r = run("campaign", "--scenarios", "mass_step", "--trajectories", "sine", "--duration", 4,
            "--workers", 1, "--out", p)
    refused(r, "not empty", "campaign")
    assert (p / "keep").read_text() == "x"
    assert sorted(x.name for x in p.iterdir()) == ["keep"]
    assert _leftovers(tmp_path) == []


def test_out_dot_is_refused_in_a_non_empty_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "thesis.tex").write_text("precious")
    r = run("campaign", "--scenarios", "nominal", "--trajectories", "sine", "--duration", 3,
            "--workers", 1, "--out", ".")
    refused(r, "not empty")
    assert (tmp_path / "thesis.tex").read_text() == "precious"
    r = run("simulate", "--trajectory", "sine", "--duration", 3, "--out", ".")
    refused(r, "not empty")
    assert sorted(x.name for x in tmp_path.iterdir()) == ["thesis.tex"]


def test_campaign_rerun_replaces_only_its_own_files(tmp_path):
    out = tmp_path / "camp"
    args = ("campaign", "--scenarios", "nominal", "--trajectories", "sine", "--duration", 3,
            "--workers", 1, "--out", out)
    r = run(*args)
    assert r.exit_code == 0, r.output
    man = json.loads((out / MANIFEST).read_text())
    assert man["command"] == "campaign"
    assert {n.split("/")[0] for n in man["files"]} == {
        "campaign.json", "report.md", "report.html", "figures"}
    assert "figures/nominal_sine_error.png" in man["files"]  # own files listed one by one
    (out / "my_notes.txt").write_text("mine")
    # issue 20: the rerun swapped figures/ whole and deleted a user's file in it
    (out / "figures" / "my_sketch.svg").write_text("mine too")
    first = (out / "campaign.json").stat().st_mtime_ns
    r = run(*args)
    assert r.exit_code == 0, r.output
    assert (out / "my_notes.txt").read_text() == "mine"
    assert (out / "campaign.json").stat().st_mtime_ns != first
    assert (out / "figures" / "nominal_sine_error.png").is_file()
    assert (out / "figures" / "my_sketch.svg").read_text() == "mine too"
    assert "figures/my_sketch.svg" not in json.loads((out / MANIFEST).read_text())["files"]
    assert _leftovers(tmp_path) == [] and _leftovers(out) == []
    # a result of another command is not a campaign result
    sim = tmp_path / "sim"
    assert run("simulate", "--trajectory", "sine", "--duration", 3, "--no-plot",
               "--out", sim).exit_code == 0
    r = run("campaign", "--scenarios", "nominal", "--trajectories", "sine", "--duration", 3,
            "--workers", 1, "--out", sim)
    refused(r, "a result of `hftc simulate`")


def test_simulate_rerun_without_plot_removes_its_old_figure(tmp_path):
    out = tmp_path / "run"
    assert run("simulate", "--trajectory", "sine", "--duration", 3, "--out", out).exit_code == 0
    assert (out / "figure.png").is_file()
    (out / "README.txt").write_text("user file")
    r = run("simulate", "--trajectory", "sine", "--duration", 3, "--no-plot", "--out", out)
    assert r.exit_code == 0, r.output
    assert not (out / "figure.png").exists()  # a stale figure would describe another run
    assert (out / "README.txt").read_text() == "user file"
    assert sorted(json.loads((out / MANIFEST).read_text())["files"]) == [
        "summary.json", "timeseries.parquet"]


def test_a_concurrent_run_into_the_same_folder_is_refused(tmp_path):
    out = tmp_path / "run"
    with OutputFolder(out, "simulate"):  # another run holds the folder
        r = run("simulate", "--trajectory", "sine", "--duration", 3, "--out", out)
        refused(r, "another hftc run is writing into")
    r = run("simulate", "--trajectory", "sine", "--duration", 3, "--no-plot", "--out", out)
    assert r.exit_code == 0, r.output
    assert not any(p.name.endswith("hftc-lock") for p in tmp_path.iterdir())


def test_out_naming_a_file_is_refused_before_the_run(tmp_path, monkeypatch):
    import hydraulic_ftc.sim.simulate as sim

    f = tmp_path / "results.txt"
    f.write_text("x")

    def no_run(*a, **k):
        raise AssertionError("the run started before --out was checked")

    monkeypatch.setattr(sim, "run_prepared", no_run)
    monkeypatch.setattr(sim, "prepare", no_run)
    refused(run("simulate", "--trajectory", "sine", "--duration", 3, "--out", f),
            "is not a folder")
    assert f.read_text() == "x"
    refused(run("campaign", "--scenarios", "nominal", "--trajectories", "sine", "--duration", 3,
                "--workers", 1, "--out", f), "is not a folder")


def test_empty_out_is_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    refused(run("simulate", "--trajectory", "sine", "--duration", 3, "--out", ""), "--out",
            "empty path")
    refused(run("campaign", "--scenarios", "nominal", "--out", ""), "empty path")
    refused(run("linear", "--out", ""), "empty path")
    assert list(tmp_path.iterdir()) == []


def test_tune_and_linear_refuse_a_foreign_folder(tmp_path):
    p = tmp_path / "P"
    p.mkdir()
    (p / "data.csv").write_text("1,2\n")
    refused(run("tune", "gains", "--generations", 1, "--population", 2, "--workers", 1,
                "--out", p), "not empty")
    refused(run("tune", "sensitivity", "--workers", 1, "--out", p), "not empty")
    refused(run("linear", "--out", p), "not empty")
    assert sorted(x.name for x in p.iterdir()) == ["data.csv"]


def test_a_failed_write_leaves_nothing_behind(tmp_path, monkeypatch):
    import hydraulic_ftc.analysis.plots as plots

    def boom(*a, **k):
        raise ConfigError("figure: simulated failure")

    monkeypatch.setattr(plots, "plot_run", boom)
    out = tmp_path / "deep" / "run"
    refused(run("simulate", "--trajectory", "sine", "--duration", 3, "--out", out), "figure")
    assert list(tmp_path.iterdir()) == []  # no folder, no temporary folder, no lock


def test_write_files_replaces_own_entries_and_refuses_a_foreign_one(tmp_path):
    out = tmp_path / "o"
    write_files(out, "demo", {"a.txt": "1", "b.txt": "2"})
    write_files(out, "demo", {"a.txt": "3"})
    assert (out / "a.txt").read_text() == "3" and not (out / "b.txt").exists()
    (out / "c.txt").write_text("user")
    with pytest.raises(ConfigError, match="was not written by"):
        write_files(out, "demo", {"a.txt": "4", "c.txt": "5"})
    assert (out / "a.txt").read_text() == "3" and (out / "c.txt").read_text() == "user"
    with pytest.raises(ConfigError, match="result of `hftc demo`"):
        write_files(out, "other", {"a.txt": "x"})


def test_a_result_written_before_manifests_is_rewritten_but_not_with_a_user_file(tmp_path):
    # results/campaign of an earlier version (no manifest): only the command's own names
    out = tmp_path / "camp"
    (out / "figures").mkdir(parents=True)
    (out / "figures" / "old.png").write_bytes(b"png")
    (out / "campaign.json").write_text(json.dumps({"thesis_table_11_2": {}, "cases": []}))
    (out / "report.md").write_text("old")
    write_files(out, "campaign", {"campaign.json": "{}", "report.md": "new"})
    assert (out / "report.md").read_text() == "new" and not (out / "figures").exists()
    assert json.loads((out / MANIFEST).read_text())["command"] == "campaign"
    other = tmp_path / "other"
    other.mkdir()
    (other / "campaign.json").write_text(json.dumps({"thesis_table_11_2": {}, "cases": []}))
    (other / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match="not empty"):
        write_files(other, "campaign", {"campaign.json": "{}"})
    assert (other / "notes.txt").read_text() == "mine"
