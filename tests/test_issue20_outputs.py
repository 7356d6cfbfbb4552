"""Issue 20, "Every command that writes goes through the output protection".

``identify``, ``experiment``, ``verify`` and ``rig run --record`` wrote into any folder
(``/`` included) and over files they did not write, one of their own inputs included;
``--out`` as a link to another file system failed after the whole run; a dangling link, a
read-only folder or a file as ``--out`` gave tracebacks; a campaign rerun swapped
``figures/`` whole (tests/test_outputs.py); a killed run's staging folders and locks were
never cleaned; an interrupted ``tune`` left the old ``gains.toml`` beside the new
checkpoint, and a new run silently replaced a checkpoint. Every test here fails on the
code before the fix.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from hydraulic_ftc.errors import ConfigError
from hydraulic_ftc.outputs import MANIFEST, OutputFile, OutputFolder, write_files
from issue8_helpers import bench_file, refused, run


def _boom(*a, **k):
    raise AssertionError("the work started before --out was checked")


def _no_work(monkeypatch):
    """The commands' work fails loudly: every refusal must come before it."""
    import hydraulic_ftc.cli_rig as cr
    import hydraulic_ftc.identify.experiment as ex
    import hydraulic_ftc.identify.recording as rc
    import hydraulic_ftc.identify.workflow as wf

    for mod, names in ((wf, ("verify", "identify")), (rc, ("read_recording",)),
                       (ex, ("friction_experiment", "leakage_experiment", "step_experiment")),
                       (cr, ("_spawn_bench", "_build_runtime"))):
        for n in names:
            monkeypatch.setattr(mod, n, _boom)


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir()
                  if p.name.startswith((".tmp-", ".hftc-probe-")) or p.name.endswith("-lock"))


@pytest.fixture(scope="module")
def rec(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("rec")
    r = run("simulate", "--trajectory", "sine", "--duration", 2, "--no-plot", "--out", d / "s")
    assert r.exit_code == 0, r.output
    return d / "s" / "timeseries.parquet"


@pytest.fixture
def unwritable(tmp_path):
    """A folder this process cannot create anything in. As root chmod does not stop us and
    no read-only mount is at hand, so /proc (nothing can be created there) stands in."""
    if os.geteuid() == 0:
        yield Path("/proc")
        return
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        yield ro
    finally:
        ro.chmod(0o755)


# --- identify, experiment: single files -------------------------------------------------

def test_identify_refuses_its_own_input_bench_as_out(tmp_path, rec, monkeypatch):
    """Issue 20: `identify rec --fit none --bench mine.toml --out mine.toml` replaced the
    user's bench file, one of its own inputs."""
    mine = bench_file(tmp_path, "mine.toml")
    before = mine.read_bytes()
    _no_work(monkeypatch)
    refused(run("identify", rec, "--fit", "none", "--bench", mine, "--out", mine),
            "--out", "inputs")
    assert mine.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine.toml"]


def test_identify_replaces_only_its_own_unchanged_files(tmp_path, rec):
    """Issue 20: identify wrote over files it did not write (the bench file and the two
    reports beside it); now only over its own, and not once they were edited."""
    user = tmp_path / "user.toml"
    user.write_text("# my bench\n")
    refused(run("identify", rec, "--fit", "none", "--out", user),
            "was not written by `hftc identify`")
    assert user.read_text() == "# my bench\n"
    (tmp_path / "b.identification.md").write_text("my notes")  # a user's file beside
    refused(run("identify", rec, "--fit", "none", "--out", tmp_path / "b.toml"),
            "was not written by `hftc identify`")
    assert not (tmp_path / "b.toml").exists()
    assert (tmp_path / "b.identification.md").read_text() == "my notes"
    out = tmp_path / "idn.toml"
    r = run("identify", rec, "--fit", "none", "--out", out)
    assert r.exit_code == 0, r.output
    assert (tmp_path / "idn.identification.md").is_file()
    r = run("identify", rec, "--fit", "none", "--out", out)  # its own: replaced
    assert r.exit_code == 0, r.output
    out.write_text(out.read_text() + "# tuned by hand\n")
    refused(run("identify", rec, "--fit", "none", "--out", out), "changed since")
    assert out.read_text().endswith("# tuned by hand\n")
    assert _leftovers(tmp_path) == []


def test_experiment_does_not_replace_a_users_csv(tmp_path):
    """Issue 20: `experiment step --out myvalves.csv` replaced a user's CSV."""
    csv = tmp_path / "myvalves.csv"
    csv.write_text("t,u_t,u_l\n0,0.5,0.5\n")
    refused(run("experiment", "step", "--out", csv), "was not written by `hftc experiment`")
    assert csv.read_text() == "t,u_t,u_l\n0,0.5,0.5\n"
    own = tmp_path / "step.csv"
    for _ in range(2):  # its own: rewritten
        r = run("experiment", "step", "--out", own)
        assert r.exit_code == 0, r.output
    assert own.read_text().startswith("t,u_t,u_l")
    refused(run("experiment", "step", "--out", tmp_path), "is a folder")
    assert _leftovers(tmp_path) == []


# --- verify: a folder -------------------------------------------------------------------

def test_verify_refuses_a_foreign_folder_and_keeps_user_files_in_its_own(tmp_path, rec):
    """Issue 20: `verify --out userdir` replaced a user's verify.md."""
    u = tmp_path / "userdir"
    u.mkdir()
    (u / "verify.md").write_text("my verification notes")
    refused(run("verify", rec, "--out", u), "not empty", "not a previous result of `hftc verify`")
    assert sorted(p.name for p in u.iterdir()) == ["verify.md"]
    assert (u / "verify.md").read_text() == "my verification notes"
    out = tmp_path / "v"
    assert run("verify", rec, "--out", out).exit_code == 0
    (out / "notes.txt").write_text("mine")
    r = run("verify", rec, "--out", out)
    assert r.exit_code == 0, r.output
    assert (out / "notes.txt").read_text() == "mine"
    man = json.loads((out / MANIFEST).read_text())
    assert man["command"] == "verify" and "verify.md" in man["files"]
    assert "notes.txt" not in man["files"] and _leftovers(tmp_path) == []


# --- every writer: /, links, unwritable folders, files ------------------------------------

def test_nothing_is_written_into_the_root_folder(rec, monkeypatch):
    """Issue 20: identify, experiment, verify and rig run wrote into `/`."""
    _no_work(monkeypatch)
    refused(run("verify", rec, "--out", "/"), "--out", "root folder")
    refused(run("identify", rec, "--out", "/hftc-issue20.toml"), "--out", "root folder")
    refused(run("experiment", "step", "--out", "/hftc-issue20.csv"), "--out", "root folder")
    refused(run("rig", "run", "--record", "/"), "--record", "root folder")
    assert not Path("/hftc-issue20.toml").exists() and not Path("/hftc-issue20.csv").exists()
    assert not Path("/verify.md").exists()


def test_out_as_a_link_to_another_file_system_works(tmp_path, rec):
    """Issue 20: `--out` as a symlink to another file system failed with a traceback after
    the whole run (the staging folder was beside the link, the final rename crossed file
    systems). /dev/shm is a tmpfs."""
    shm = Path(tempfile.mkdtemp(prefix="hftc-issue20-", dir="/dev/shm"))
    try:
        assert os.stat(shm).st_dev != os.stat(tmp_path).st_dev
        for name in ("v", "sim"):
            (shm / name).mkdir()
            (tmp_path / name).symlink_to(shm / name)
        r = run("verify", rec, "--out", tmp_path / "v")
        assert r.exit_code == 0, r.output
        assert (shm / "v" / "verify.md").is_file()
        r = run("simulate", "--trajectory", "sine", "--duration", 2, "--no-plot",
                "--out", tmp_path / "sim")
        assert r.exit_code == 0, r.output
        assert (shm / "sim" / "summary.json").is_file()
        (tmp_path / "shm").symlink_to(shm)  # a single file through a linked folder
        r = run("identify", rec, "--fit", "none", "--out", tmp_path / "shm" / "idn.toml")
        assert r.exit_code == 0, r.output
        assert (shm / "idn.toml").is_file()
        assert _leftovers(tmp_path) == [] and _leftovers(shm) == []
    finally:
        shutil.rmtree(shm, ignore_errors=True)


def test_dangling_link_unwritable_folder_or_file_as_out_is_refused_before_the_work(
        tmp_path, rec, monkeypatch, unwritable):
    """Issue 20: a dangling symlink, a read-only folder or an existing file as --out of
    verify / identify / experiment / rig run gave tracebacks (after the work)."""
    _no_work(monkeypatch)
    dang = tmp_path / "dang"
    dang.symlink_to(tmp_path / "nowhere")
    f = tmp_path / "file.txt"
    f.write_text("x")
    ro = unwritable / "hftc-issue20"
    for out, msg in ((dang, "does not exist"), (f, "is not a folder"), (ro, "cannot write")):
        refused(run("verify", rec, "--out", out), "--out", msg)
        refused(run("rig", "run", "--record", out), "--record", msg)
    (tmp_path / "dang.toml").symlink_to(tmp_path / "nowhere.toml")
    (tmp_path / "dang.csv").symlink_to(tmp_path / "nowhere.csv")
    refused(run("identify", rec, "--out", tmp_path / "dang.toml"), "--out", "does not exist")
    refused(run("experiment", "step", "--out", tmp_path / "dang.csv"), "does not exist")
    refused(run("identify", rec, "--out", ro / "b.toml"), "--out", "cannot write")
    refused(run("identify", rec, "--out", tmp_path), "--out", "is a folder")
    refused(run("experiment", "step", "--out", ro / "e.csv"), "--out", "cannot write")
    assert f.read_text() == "x" and not (tmp_path / "nowhere").exists()


def test_rig_run_record_is_a_protected_folder(tmp_path, monkeypatch):
    """Issue 20: `rig run --record` wrote into any folder; now a foreign non-empty one is
    refused before the bench is spawned, and so is a folder whose own files include one
    of the run's inputs."""
    _no_work(monkeypatch)
    u = tmp_path / "u"
    u.mkdir()
    (u / "summary.json").write_text("{}")
    (u / "thesis.tex").write_text("precious")
    refused(run("rig", "run", "--record", u), "--record", "not empty")
    assert sorted(p.name for p in u.iterdir()) == ["summary.json", "thesis.tex"]
    own = tmp_path / "own"
    with OutputFolder(own, "rig run") as fo:  # a previous result listing summary.json
        fo.register(["summary.json"])
        (own / "summary.json").write_text("{}")
        fo.finish()
    refused(run("rig", "run", "--record", own, "--settings", own / "summary.json"),
            "--record", "inputs")
    assert _leftovers(tmp_path) == []


def test_rig_run_lists_its_recording_and_a_rerun_keeps_a_users_file(tmp_path):
    """Issue 20: `rig run --record` bypassed the output folder mechanism: now its files are
    listed in the manifest (complete after the run) and a rerun keeps a user's file."""
    from test_rig_e2e import _cmd, _env

    out = tmp_path / "run"
    with OutputFolder(out, "rig run") as fo:  # a previous result (one file), a user's file
        fo.register(["summary.json"])
        (out / "summary.json").write_text('{"old": true}')
        fo.finish()
    (out / "notes.txt").write_text("mine")
    p = subprocess.run(_cmd(tmp_path, out, 3.0), env=_env(), capture_output=True,
                       text=True, timeout=600)
    assert p.returncode in (0, 1), p.stdout + p.stderr
    man = json.loads((out / MANIFEST).read_text())
    assert man["command"] == "rig run" and "incomplete" not in man
    assert {"recording.parquet", "summary.json", "virtual_bench.log"} <= set(man["files"])
    assert "old" not in json.loads((out / "summary.json").read_text())
    assert (out / "notes.txt").read_text() == "mine"
    assert _leftovers(tmp_path) == []


# --- leftovers of killed runs -----------------------------------------------------------

def test_leftovers_of_a_killed_run_are_cleaned_by_the_next_but_not_a_live_runs(tmp_path):
    """Issue 20: a SIGKILLed run left `.tmp-NAME-*` staging folders and `.NAME.hftc-lock`
    files that no rerun cleaned."""
    out = tmp_path / "camp"
    stale = tmp_path / ".tmp-camp-k1ll3d00"
    stale.mkdir()
    (stale / "report.md").write_text("half written")
    (tmp_path / ".camp.hftc-lock").write_text("")
    other = tmp_path / ".tmp-camp-2-abcd1234"  # another target's (camp-2): not ours
    other.mkdir()
    write_files(out, "demo", {"a.txt": "1"})
    assert not stale.exists() and not (tmp_path / ".camp.hftc-lock").exists()
    assert other.is_dir()
    with OutputFolder(out, "demo") as live:  # a live run: its lock says so
        st = live.staging
        with pytest.raises(ConfigError, match="another hftc run"):
            write_files(out, "demo", {"a.txt": "2"})
        assert st.is_dir()
    assert (out / "a.txt").read_text() == "1"


_KILLED = """
import sys, time
from hydraulic_ftc.outputs import OutputFolder
fo = OutputFolder(sys.argv[1], "campaign").acquire()
(fo.staging / "report.md").write_text("half written")
print("staged", flush=True)
time.sleep(600)
"""


def test_a_sigkilled_campaigns_staging_and_lock_are_cleaned_by_the_rerun(tmp_path):
    """Issue 20: a SIGKILLed campaign left `.tmp-ci*` folders and lock files; the rerun now
    removes them (and refuses to run while the first is alive)."""
    out = tmp_path / "ci"
    args = ("campaign", "--scenarios", "nominal", "--trajectories", "sine", "--duration", 2,
            "--workers", 1, "--out", out)
    p = subprocess.Popen([sys.executable, "-c", _KILLED, str(out)], stdout=subprocess.PIPE,
                         text=True)
    try:
        assert p.stdout.readline().strip() == "staged"
        assert len(_leftovers(tmp_path)) == 2  # the staging folder and the lock
        refused(run(*args), "another hftc run is writing into")
        assert len(_leftovers(tmp_path)) == 2  # a live run's: untouched
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait()
    r = run(*args)
    assert r.exit_code == 0, r.output
    assert _leftovers(tmp_path) == [] and (out / "report.md").read_text() != "half written"


# --- tune's checkpoint ------------------------------------------------------------------

def test_an_interrupted_tune_leaves_a_resumable_checkpoint_marked_incomplete(tmp_path,
                                                                               monkeypatch):
    """Issue 20: an interrupted `tune` in a previous result's folder left the old gains.toml
    beside the new run's checkpoint; a new run without --resume silently replaced the
    checkpoint. Now: refused without --resume / --overwrite; with --overwrite the old result
    goes when the new run starts and the manifest says incomplete until it ends."""
    out = tmp_path / "g"
    base = ("tune", "gains", "--population", 2, "--duration", 1, "--workers", 1, "--out", out)
    r = run(*base, "--generations", 1)
    assert r.exit_code == 0, r.output
    assert (out / "gains.toml").is_file() and (out / "checkpoint.pkl").is_file()
    ck_before = (out / "checkpoint.pkl").read_bytes()
    refused(run(*base, "--generations", 1), "--out", "1 generations", "--resume", "--overwrite")
    assert (out / "checkpoint.pkl").read_bytes() == ck_before

    import hydraulic_ftc.tuning.ga as ga

    real = ga.run_ga

    def interrupted(*a, progress=None, **k):  # Ctrl-C after the first generation
        def cb(rec):
            raise KeyboardInterrupt
        return real(*a, progress=cb, **k)

    monkeypatch.setattr(ga, "run_ga", interrupted)
    r = run(*base, "--generations", 3, "--overwrite")
    assert r.exit_code == 130, r.output
    assert "incomplete" in " ".join(r.output.split())
    assert sorted(p.name for p in out.iterdir()) == [MANIFEST, "checkpoint.pkl"]
    man = json.loads((out / MANIFEST).read_text())
    assert man["incomplete"] is True and man["files"] == ["checkpoint.pkl"]
    monkeypatch.setattr(ga, "run_ga", real)
    r = run("tune", "gains", "--generations", 2, "--workers", 1, "--out", out,
            "--resume", out / "checkpoint.pkl")
    assert r.exit_code == 0, r.output
    man = json.loads((out / MANIFEST).read_text())
    assert "incomplete" not in man and "gains.toml" in man["files"]
    assert len(json.loads((out / "summary.json").read_text())["history"]) == 2


# --- the mechanism ----------------------------------------------------------------------

def test_output_file_ownership_is_by_manifest_and_content(tmp_path):
    """Issue 20: single-file outputs had no way to know a file was the command's own; the
    hidden per-file manifest lists it with its SHA-256."""
    out = tmp_path / "x.csv"
    for text in ("1\n", "2\n"):
        with OutputFile(out, "demo", suffix=".csv", companions=(".md",)) as fo:
            (fo.staging / "x.csv").write_text(text)
            (fo.staging / "x.md").write_text("report")
            fo.commit()
    assert out.read_text() == "2\n" and (tmp_path / "x.md").read_text() == "report"
    with OutputFile(out, "demo", suffix=".csv", companions=(".md",)) as fo:  # no report now
        (fo.staging / "x.csv").write_text("3\n")
        fo.commit()
    assert not (tmp_path / "x.md").exists()
    with pytest.raises(ConfigError, match="result|not written by `hftc other`"):
        OutputFile(out, "other", suffix=".csv").acquire()
    with pytest.raises(ConfigError, match="must end in .csv"):
        OutputFile(tmp_path / "x.txt", "demo", suffix=".csv").acquire()
    assert out.read_text() == "3\n" and _leftovers(tmp_path) == []


def test_simulate_and_tune_never_replace_their_own_input(tmp_path, monkeypatch):
    """Issue 20, "never over one of its own inputs": a rerun removes the previous result's
    files, so an input that is one of them (a preset the previous `tune` wrote, read by
    `tune estimator --gains out/gains.toml --out out`) would vanish; refused before the
    work (same device and inode, whatever the path spelling)."""
    import hydraulic_ftc.sim.simulate as sim

    monkeypatch.setattr(sim, "run_prepared", _boom)
    shipped = Path(__file__).parents[1] / "src/hydraulic_ftc/data/presets/gains_tuned.toml"
    out = tmp_path / "t"
    write_files(out, "tune", {"gains.toml": shipped.read_text(), "summary.md": "old"})
    refused(run("tune", "estimator", "--gains", out / "gains.toml", "--generations", 1,
                "--population", 2, "--duration", 1, "--workers", 1, "--out", out),
            "--out", "inputs")
    assert (out / "gains.toml").read_text() == shipped.read_text()
    s = tmp_path / "s"
    write_files(s, "simulate", {"ref.csv": "t,x\n0,0\n1,0.01\n"})
    refused(run("simulate", "--trajectory", tmp_path / "s" / ".." / "s" / "ref.csv",
                "--duration", 1, "--out", s), "--out", "inputs")
    assert (s / "ref.csv").is_file()


def test_subfolders_are_merged_and_a_rerun_removes_only_its_own_files_in_them(tmp_path):
    """Issue 20: a rerun swapped a subfolder (campaign's figures/) whole, deleting a user's
    file in it; now own files are listed one by one (`figs/a.png`) and only they go."""
    out = tmp_path / "o"

    def figs(*names):
        def make(p):
            p.mkdir()
            for n in names:
                (p / n).write_text(n)
        return make

    write_files(out, "demo", {"figs": figs("a.png", "b.png"), "r.md": "1"})
    assert {"figs", "figs/a.png", "figs/b.png"} <= set(
        json.loads((out / MANIFEST).read_text())["files"])
    (out / "figs" / "mine.txt").write_text("mine")
    write_files(out, "demo", {"figs": figs("a.png"), "r.md": "2"})
    assert sorted(p.name for p in (out / "figs").iterdir()) == ["a.png", "mine.txt"]
    write_files(out, "demo", {"r.md": "3"})  # no figures now: own ones go, the folder stays
    assert sorted(p.name for p in (out / "figs").iterdir()) == ["mine.txt"]
    assert json.loads((out / MANIFEST).read_text())["files"] == ["r.md"]
    write_files(out, "demo", {"figs": figs("a.png"), "r.md": "4"})  # merged, not claimed
    files = json.loads((out / MANIFEST).read_text())["files"]
    assert "figs/a.png" in files and "figs" not in files
    write_files(out, "demo", {"r.md": "5"})
    assert sorted(p.name for p in (out / "figs").iterdir()) == ["mine.txt"]
    (out / "figs" / "mine.txt").unlink()
    write_files(out, "demo", {"r.md": "6"})
    assert (out / "figs").is_dir()  # a folder we did not make is never removed
