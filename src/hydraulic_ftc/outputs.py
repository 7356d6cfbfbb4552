"""Safe output folders: a command writes only its own files, atomically, one run at a time.

Every command that writes results (``simulate``, ``campaign``, ``tune``, ``linear``,
``robustness``, ``verify``, ``rig run --record``) goes through :class:`OutputFolder`; the
single-file outputs (``identify``'s bench TOML and reports, ``experiment``'s CSV) through
:class:`OutputFile`, the same mechanism applied to a group of files in a folder:

* **checked before the run** (:meth:`OutputFolder.check`): the path must not be empty, must
  not be ``/``, must not name an existing file or a dangling symbolic link, the nearest
  existing folder must take a new file (a probe file is created and removed: ``os.access``
  says yes to root on a read-only file system), and an existing folder must be empty or a
  previous result of the *same* command (it holds the manifest :data:`MANIFEST` written by
  that command); none of its own files that a rerun replaces may be one of the run's
  ``inputs`` (same device and inode). Anything else is refused with a
  :class:`~hydraulic_ftc.errors.ConfigError` naming the option, before any work is done
  and before anything is written;
* **locked** for the whole run (an ``flock`` on ``.NAME.hftc-lock`` next to the folder), so
  two runs into the same folder cannot mix their files: the second is refused. Under the
  lock, the leftovers of a killed run into the same target (staging folders
  ``.tmp-NAME-xxxxxxxx``, half-written manifests and checkpoints) are removed: no live run
  holds that lock;
* **written atomically**: files are produced in a temporary folder on the target's file
  system (symbolic links of the path resolved first; beside the target, or inside it when
  it is a mount point); only when all exist are they moved in (each move an atomic
  ``rename``). Subfolders (``figures/``) are merged file by file and listed entry by entry
  in the manifest (``figures/a.png``), so a file someone put there stays. Files the
  previous result of the command listed but this run did not write (``figure.png`` after a
  ``--no-plot`` rerun) are removed; every other file in the folder is left alone. The
  manifest lists old and new entries while the files move and is replaced last;
* **written as the run goes** (:meth:`OutputFolder.register`, a checkpoint, a recording):
  the files are listed first; with ``fresh=True`` the previous result's other files go at
  once and the manifest says ``"incomplete": true`` until :meth:`OutputFolder.finish` or
  :meth:`OutputFolder.commit`, so an interrupted run never leaves an old result beside
  new files it does not match.

Nothing here deletes a file the command did not write itself.
"""

from __future__ import annotations

import datetime as _dt
import errno
import fcntl
import hashlib
import json
import os
import re
import shutil
import tempfile
from pathlib import Path

from hydraulic_ftc.errors import ConfigError

MANIFEST = ".hftc-manifest.json"
MANIFEST_TOOL = "hydraulic_ftc"
_STAGING_TAIL = re.compile(r"[a-z0-9_]{8}")  # tempfile.mkdtemp's random part


def read_manifest(folder: Path) -> dict | None:
    """The manifest of a result folder, or None if there is none (or it is unreadable)."""
    f = Path(folder) / MANIFEST
    try:
        doc = json.loads(f.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("tool") != MANIFEST_TOOL:
        return None
    files = doc.get("files")
    if not isinstance(files, list) or not all(isinstance(n, str) for n in files):
        return None
    return doc


# results written before manifests existed (same names, recognisable JSON): accepted as a
# previous result of the command when the folder holds nothing else, so that an existing
# results/campaign of an earlier version can be rewritten; any other file makes it foreign
LEGACY = {
    "simulate": ({"timeseries.parquet", "summary.json", "figure.png"}, "summary.json",
                 ("summary", "run")),
    "campaign": ({"campaign.json", "report.md", "report.html", "figures"}, "campaign.json",
                 ("thesis_table_11_2", "cases")),
    "tune": ({"gains.toml", "estimator.toml", "summary.md", "summary.json", "convergence.png",
              "checkpoint.pkl"}, "summary.json", ("history",)),
    "tune sensitivity": ({"sensitivity.json", "sensitivity.md", "sensitivity.png"},
                         "sensitivity.json", ("ranges", "eps")),
    "verify": ({"verify.json", "verify.md", "fig_11_1_cylinder1.png", "fig_11_2_cylinder2.png",
                "fig_11_3_position.png"}, "verify.json",
               ("source", "model", "mechanical_equation")),
    "rig run": ({"recording.tdms", "recording.parquet", "summary.json", "virtual_bench.log"},
                "summary.json", ("samples_run", "samples_recorded")),
    "linear": ({f"{n}.png" for n in (
        "natural_frequency", "natural_frequency_mass", "bode_valve_force", "linear_vs_nonlinear",
        "load_plants_bode", "force_open_loop_bode", "force_closed_loop_bode", "force_step",
        "force_discrete_step")} | {"linear_summary.json", "linear_summary.md"},
        "linear_summary.json", ("natural_frequencies",)),
}


def legacy_files(folder: Path, command: str) -> list[str] | None:
    """Entries of a pre-manifest result of ``command`` in ``folder``, else None."""
    spec = LEGACY.get(command)
    if spec is None:
        return None
    names, sig, keys = spec
    try:
        entries = {e.name for e in os.scandir(folder)}
        doc = json.loads((Path(folder) / sig).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not entries or not entries <= names or not isinstance(doc, dict) \
            or not all(k in doc for k in keys):
        return None
    return sorted(entries)


def _own_name(name: str) -> bool:
    """A manifest entry is a relative path inside the folder (``figures/a.png``), no tricks."""
    if not name or "\\" in name or "\0" in name or name.startswith("/"):
        return False
    parts = name.split("/")
    return all(p not in ("", ".", "..") for p in parts) and parts[0] != MANIFEST


def _is_staging(name: str, target: str) -> bool:
    """``.tmp-TARGET-xxxxxxxx``: a staging folder of ``target`` (tempfile's random part)."""
    pre = f".tmp-{target}-"
    return name.startswith(pre) and _STAGING_TAIL.fullmatch(name[len(pre):]) is not None


def resolve_output(path: str | Path, option: str = "--out") -> Path:
    """The absolute path with every symbolic link resolved; a dangling link is refused.

    Temporary files go next to the *resolved* target, so ``--out`` may be a link to a
    folder on another file system (the final moves are ``rename`` calls)."""
    a = Path(path).absolute()
    for q in (a, *a.parents):
        if q.is_symlink() and not q.exists():
            raise ConfigError(f"{option}: {q} is a symbolic link to {os.readlink(q)}, which "
                              "does not exist; create the target or choose another path")
    return Path(os.path.realpath(a))


def input_files(*candidates) -> list[Path]:
    """The existing files among a command's path-or-name options (``--bench``, ``--gains``
    ``mine.toml``, ``--trajectory x.csv``; preset names that are no file drop out): the
    ``inputs`` an output may not replace."""
    out = []
    for c in candidates:
        if c is None or (isinstance(c, str) and not c.strip()):
            continue
        try:
            if Path(c).is_file():
                out.append(Path(c))
        except (OSError, ValueError, TypeError):
            pass
    return out


def _nearest_existing(p: Path) -> Path:
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _probe(folder: Path, option: str) -> None:
    """Create and remove a file in ``folder``: the real test of "can we write here"
    (``os.access`` says yes to root on a read-only file system or in ``/proc``)."""
    if not folder.is_dir():
        raise ConfigError(f"{option}: {folder} is not a folder")
    try:
        fd, name = tempfile.mkstemp(prefix=".hftc-probe-", dir=folder)
    except OSError as e:
        raise ConfigError(f"{option}: cannot write into {folder}: "
                          f"{e.strerror or e}") from None
    os.close(fd)
    os.unlink(name)


def _same_file(a: Path, b: Path) -> bool:
    try:
        sa, sb = os.stat(a), os.stat(b)
    except OSError:
        return False
    return (sa.st_dev, sa.st_ino) == (sb.st_dev, sb.st_ino)


def _input_at(path: Path, inputs) -> Path | None:
    """The input of ``inputs`` that ``path`` (a file, or any file below a folder) is."""
    if not inputs:
        return None
    if path.is_dir() and not path.is_symlink():
        for d, _, files in os.walk(path):
            for f in files:
                hit = _input_at(Path(d) / f, inputs)
                if hit is not None:
                    return hit
        return None
    for i in inputs:
        if i is not None and _same_file(path, Path(i)):
            return Path(i)
    return None


def _previous(folder: Path, command: str) -> tuple[list[str], set[str]]:
    """(own entries, entries owned whole) of the previous result of ``command`` in ``folder``.

    Folders listed by a manifest of format 2 are owned entry by entry (a rerun removes only
    the files listed below them); older manifests and pre-manifest results listed a
    subfolder by name only: it is owned whole."""
    if not folder.is_dir():
        return [], set()
    doc = read_manifest(folder)
    if doc is None:
        names = legacy_files(folder, command) or []
        return names, {n for n in names if (folder / n).is_dir()}
    if doc.get("command") != command:
        return [], set()
    names = [n for n in doc["files"] if _own_name(n)]
    if doc.get("format", 1) >= 2:
        return names, set()
    return names, {n for n in names if "/" not in n and (folder / n).is_dir()
                   and not (folder / n).is_symlink()}


def check_output_path(path: str | Path, command: str, option: str = "--out",
                      inputs=()) -> Path:
    """Refuse an output path the command may not write into (see module docstring)."""
    if isinstance(path, str) and not path.strip():
        raise ConfigError(f"{option}: empty path; name an output folder")
    p = Path(path)
    real = resolve_output(p, option)
    if real == Path(real.anchor):
        raise ConfigError(f"{option}: refusing to write into the root folder {real} (choose "
                          "a new or empty folder)")
    if real.exists() and not real.is_dir():
        raise ConfigError(f"{option}: {p} exists and is not a folder")
    if real.is_dir():
        try:
            entries = [e.name for e in os.scandir(real) if not _is_staging(e.name, real.name)]
        except OSError as e:
            raise ConfigError(f"{option}: cannot read folder {p}: {e.strerror}") from None
        if entries and legacy_files(real, command) is None:
            doc = read_manifest(real)
            if doc is None or doc.get("command") != command:
                what = ("a result of `hftc " + str(doc.get("command")) + "`"
                        if doc is not None else "not a previous result of `hftc " + command + "`")
                raise ConfigError(
                    f"{option}: folder {p} is not empty and is {what}; refusing to write into "
                    "it (choose a new or empty folder; nothing was changed)")
        _probe(real, option)
    # the nearest existing ancestor must be a folder we can write into (lock, staging)
    anc = _nearest_existing(real.parent)
    if not anc.is_dir():
        raise ConfigError(f"{option}: {anc} is not a folder, cannot create {p}")
    _probe(anc, option)
    for n in _previous(real, command)[0]:  # what a rerun replaces or removes
        hit = _input_at(real / n, inputs)
        if hit is not None:
            raise ConfigError(f"{option}: {p / n} is one of this run's inputs ({hit}) and "
                              "would be replaced; choose another output folder")
    return p


def _take_lock(lp: Path, option: str, what: Path) -> int:
    """An exclusive flock on ``lp`` (created if needed); ConfigError if another run holds it."""
    while True:
        fd = os.open(lp, os.O_CREAT | os.O_RDWR, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            os.close(fd)
            if e.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                raise ConfigError(
                    f"{option}: another hftc run is writing into {what} "
                    "right now; wait for it or choose another folder") from None
            raise
        try:  # the file may have been unlinked by the previous holder in between
            same = os.stat(lp).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)


def _clean_stale_staging(folder: Path, target: str) -> None:
    """Remove staging folders of ``target`` left by a killed run (called under its lock:
    no live run of the same target exists, the lock says so)."""
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return
    for e in entries:
        if _is_staging(e.name, target) and e.is_dir(follow_symlinks=False):
            shutil.rmtree(e.path, ignore_errors=True)


def _tree(root: Path) -> tuple[list[str], list[str]]:
    """(folders, files) below ``root`` as relative POSIX paths, shallow first."""
    dirs, files = [], []
    for d, dn, fn in os.walk(root):
        rel = Path(d).relative_to(root)
        for n in list(dn):
            if (Path(d) / n).is_symlink():
                dn.remove(n)
                files.append((rel / n).as_posix())
            else:
                dirs.append((rel / n).as_posix())
        files += [(rel / n).as_posix() for n in fn]
    return sorted(dirs, key=lambda s: s.count("/")), sorted(files)


def _depth(rel: str) -> int:
    return rel.count("/")


class OutputFolder:
    """The output folder of one command run (use as a context manager).

    ``with OutputFolder(out, "simulate") as folder: ...`` checks and locks at entry;
    write files into :attr:`staging`, then :meth:`commit`. On exit (also on an exception
    or an interrupt) the lock is released and the staging folder removed.

    ``inputs``: files this run reads; an own entry a rerun would replace or remove must not
    be one of them (compared by device and inode, so links and ``..`` do not hide it).
    """

    def __init__(self, path: str | Path, command: str, option: str = "--out", inputs=()):
        self.path = Path(path) if not isinstance(path, str) or path.strip() else path
        self.raw = path
        self.command = command
        self.option = option
        self.inputs = tuple(Path(i) for i in inputs if i is not None)
        self.real: Path | None = None
        self._lock_fd: int | None = None
        self._lock_path: Path | None = None
        self._staging: Path | None = None
        self._created: list[Path] = []
        self._registered: list[str] | None = None
        self._fresh = False
        self._finished = False
        self._made_dir = False

    # -- checks and lock -------------------------------------------------------------------
    def check(self) -> None:
        self.path = check_output_path(self.raw, self.command, self.option, self.inputs)
        self.real = resolve_output(self.path, self.option)

    def _make_parents(self) -> None:
        missing = []
        d = self.real.parent
        while not d.exists():
            missing.append(d)
            d = d.parent
        for m in reversed(missing):
            m.mkdir()
            self._created.append(m)

    def _stage_dirs(self) -> list[Path]:
        """Where staging folders go: beside the target, or inside it when it is the root of
        another file system (a mount point: its parent is elsewhere)."""
        r = self.real
        try:
            if r.is_dir() and os.stat(r).st_dev != os.stat(r.parent).st_dev:
                return [r, r.parent]
        except OSError:
            pass
        return [r.parent, r] if r.is_dir() else [r.parent]

    def acquire(self) -> OutputFolder:
        """Check the path and take the lock (raises ConfigError if another run holds it)."""
        self.check()
        self._make_parents()
        lp = self.real.parent / f".{self.real.name}.hftc-lock"
        try:
            fd = _take_lock(lp, self.option, self.path)
        except BaseException:
            self.release()
            raise
        self._lock_fd, self._lock_path = fd, lp
        try:
            # re-check under the lock: another run may have written into the folder meanwhile
            self.check()
            self._clean_stale()
        except BaseException:
            self.release()
            raise
        return self

    def _clean_stale(self) -> None:
        """Leftovers of a killed run into this target (we hold its lock: not a live run's):
        staging folders beside it, half-written manifests and checkpoints inside it."""
        for d in self._stage_dirs():
            _clean_stale_staging(d, self.real.name)
        if self.real.is_dir():
            for e in os.scandir(self.real):
                for pre in (".tmp-manifest-", ".ckpt-", ".hftc-probe-"):
                    if e.name.startswith(pre) and e.is_file(follow_symlinks=False) \
                            and _STAGING_TAIL.fullmatch(e.name[len(pre):]):
                        os.unlink(e.path)

    def release(self) -> None:
        if self._staging is not None:
            shutil.rmtree(self._staging, ignore_errors=True)
            self._staging = None
        if self._fresh and not self._finished and self.real is not None \
                and not any((self.real / n).exists() for n in self._registered):
            # a fresh result registered, then nothing written (a run that failed early)
            self._manifest_path().unlink(missing_ok=True)
            if self._made_dir:
                try:
                    self.real.rmdir()
                except OSError:
                    pass
        if self._lock_fd is not None:
            try:
                if self._lock_path is not None:
                    self._lock_path.unlink(missing_ok=True)
            finally:
                fcntl.flock(self._lock_fd, fcntl.LOCK_UN)
                os.close(self._lock_fd)
                self._lock_fd = None
        # parents this run created and left empty (a failed run) go again
        for d in reversed(self._created):
            try:
                d.rmdir()
            except OSError:
                break
        self._created = []

    def __enter__(self) -> OutputFolder:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()

    # -- writing ---------------------------------------------------------------------------
    @property
    def staging(self) -> Path:
        """A temporary folder on the target's file system (atomic moves)."""
        if self._lock_fd is None:
            raise RuntimeError("OutputFolder: acquire() before writing")
        if self._staging is None:
            self._staging = Path(tempfile.mkdtemp(prefix=f".tmp-{self.real.name}-",
                                                  dir=self._stage_dirs()[0]))
        return self._staging

    def _manifest_path(self) -> Path:
        return self.real / MANIFEST

    def _previous_files(self) -> list[str]:
        return _previous(self.real, self.command)[0]

    def _write_manifest(self, names: list[str], incomplete: bool = False) -> None:
        doc = {
            "tool": MANIFEST_TOOL,
            "format": 2,
            "command": self.command,
            "files": sorted(set(names)),
            "written_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "note": "written by hydraulic_ftc; the files listed are replaced by the next run "
                    "of the same command into this folder, other files are left alone",
        }
        if incomplete:
            doc["incomplete"] = True
            doc["note"] += "; incomplete: the run has not finished (or was interrupted)"
        _write_json(self._manifest_path(), doc)

    def _ensure_dir(self) -> None:
        if not self.real.is_dir():
            self.real.mkdir()
            self._made_dir = True
        self._created = []  # the folder now holds a result: keep its parents

    def register(self, names: list[str], fresh: bool = False) -> None:
        """Create the folder (if needed) and list ``names`` as own files before writing them
        directly (a checkpoint updated during a run, a recording written as it runs).

        ``fresh``: this run starts a new result: the previous result's own files other than
        ``names`` are removed now (none of them would match what follows) and the manifest
        says ``"incomplete": true`` until :meth:`finish` or :meth:`commit`."""
        if self._lock_fd is None:
            raise RuntimeError("OutputFolder: acquire() before writing")
        self._ensure_dir()
        prev, whole = _previous(self.real, self.command)
        self._registered = list(names)
        self._fresh = fresh
        if fresh:
            self._write_manifest(prev + list(names), incomplete=True)
            self._remove_own([n for n in prev if n not in names], whole, set(names))
            self._write_manifest(list(names), incomplete=True)
        else:
            self._write_manifest(prev + list(names))

    def finish(self) -> None:
        """The registered files are complete: the manifest loses its ``incomplete`` mark."""
        if self._lock_fd is None or self._registered is None:
            raise RuntimeError("OutputFolder: register() before finish()")
        self._write_manifest([n for n in self._registered if (self.real / n).exists()])
        self._finished = True

    def _remove_own(self, stale: list[str], whole: set[str], keep_dirs: set[str]) -> None:
        """Remove own entries (deepest first); a folder only when empty, unless owned whole
        (a result of an earlier version), then it goes with everything in it."""
        trash = None
        for rel in sorted(stale, key=_depth, reverse=True):
            d = self.real / rel
            if d.is_symlink() or d.is_file():
                d.unlink(missing_ok=True)
            elif d.is_dir():
                if rel in whole and rel not in keep_dirs:
                    if trash is None:
                        trash = Path(tempfile.mkdtemp(prefix=f".tmp-{self.real.name}-",
                                                      dir=self._stage_dirs()[0]))
                    os.replace(d, trash / rel.replace("/", "_"))
                else:
                    try:
                        d.rmdir()
                    except OSError:
                        pass  # holds a file this command did not write: left alone
        if trash is not None:
            shutil.rmtree(trash, ignore_errors=True)

    def commit(self, keep: tuple[str, ...] = ()) -> dict[str, Path]:
        """Move every entry of :attr:`staging` into the folder; drop stale own entries.

        Subfolders are merged file by file, not swapped: a file someone put into
        ``figures/`` stays. ``keep``: own entries written directly into the folder (e.g.
        ``checkpoint.pkl``) that stay listed although they are not in the staging folder.
        """
        if self._lock_fd is None:
            raise RuntimeError("OutputFolder: acquire() before writing")
        stage = self.staging
        new_dirs, new_files = _tree(stage)
        bad = [n for n in new_dirs + new_files if not _own_name(n)]
        if bad:
            raise RuntimeError(f"OutputFolder: cannot commit entries {bad}")
        old, whole = _previous(self.real, self.command)
        olds = set(old)

        def own(rel: str) -> bool:
            return rel in olds or any(rel.startswith(w + "/") for w in whole)

        for rel in new_dirs + new_files:  # before moving anything: never replace what we
            dest = self.real / rel       # did not write
            is_dir_ok = rel in new_dirs and dest.is_dir() and not dest.is_symlink()
            if (dest.exists() or dest.is_symlink()) and not is_dir_ok and not own(rel):
                raise ConfigError(f"{self.option}: {self.path / rel} exists but was not "
                                  f"written by `hftc {self.command}`; refusing to replace it")
        self._ensure_dir()
        # a folder someone else made is merged into but not listed: never removed by us
        foreign = {rel for rel in new_dirs if (self.real / rel).is_dir() and not own(rel)}
        newset = (set(new_dirs) - foreign) | set(new_files)
        kept = [k for k in keep if (self.real / k).exists()]
        # a kill from here on leaves every entry listed (the next run may replace them)
        self._write_manifest(sorted(olds | newset | set(kept)), incomplete=True)
        trash = stage / ".old"
        trash.mkdir()
        k = 0
        for rel in new_dirs:
            dest = self.real / rel
            if dest.is_symlink() or (dest.exists() and not dest.is_dir()):
                os.replace(dest, trash / str(k))
                k += 1
            dest.mkdir(exist_ok=True)
        written = {}
        for rel in new_files:
            dest = self.real / rel
            if dest.is_dir() and not dest.is_symlink():
                os.replace(dest, trash / str(k))  # our own previous folder of that name
                k += 1
            os.replace(stage / rel, dest)
            if "/" not in rel:
                written[rel] = self.path / rel
        for rel in new_dirs:
            if "/" not in rel:
                written[rel] = self.path / rel
        stale = [n for n in old if n not in newset and n not in keep]
        self._remove_own(stale, whole, set(new_dirs))
        self._write_manifest(sorted(newset | set(kept)))
        shutil.rmtree(stage, ignore_errors=True)
        self._staging = None
        self._finished = True
        return written


def _write_json(path: Path, doc: dict) -> None:
    fd, tmp = tempfile.mkstemp(prefix=".tmp-manifest-", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(doc, fh, indent=2)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class OutputFile(OutputFolder):
    """One output file and its companions beside it (``identify``'s bench TOML and its
    reports, ``experiment``'s CSV): the same checks, lock and staging as a folder.

    The folder around the file is the user's, so ownership is recorded per file: a hidden
    manifest ``.NAME.hftc-manifest.json`` beside the file lists the files of the group with
    their SHA-256. A file is replaced only if it is listed there *and unchanged* since (a
    bench file the user edited, or any file not written by the command, is refused), and
    never if it is one of the run's ``inputs``.

    ``companions``: suffixes of the other files of the group, appended to the file's stem
    (``(".identification.md",)``). ``suffix``: the extension the file must have.
    """

    def __init__(self, path: str | Path, command: str, option: str = "--out",
                 companions: tuple[str, ...] = (), inputs=(), suffix: str | None = None):
        super().__init__(path, command, option, inputs)
        self.companions = tuple(companions)
        self.suffix = suffix

    @property
    def names(self) -> list[str]:
        return [self.real.name] + [self.real.stem + s for s in self.companions]

    @property
    def file(self) -> Path:
        """The output file (as given, links not resolved)."""
        return Path(self.path)

    def _manifest_path(self) -> Path:
        return self.real.parent / f".{self.real.name}{MANIFEST}"

    def _stage_dirs(self) -> list[Path]:
        return [self.real.parent]

    def _clean_stale(self) -> None:  # the folder around the file is shared: staging only
        _clean_stale_staging(self.real.parent, self.real.name)

    def _doc(self) -> dict | None:
        try:
            doc = json.loads(self._manifest_path().read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        if not isinstance(doc, dict) or doc.get("tool") != MANIFEST_TOOL \
                or doc.get("command") != self.command or not isinstance(doc.get("sha256"), dict):
            return None
        return doc

    def _owns(self, doc: dict | None, name: str) -> bool:
        d = self.real.parent / name
        if doc is None or name not in doc.get("files", ()) or d.is_symlink() \
                or not d.is_file():
            return False
        sums = doc["sha256"].get(name)
        return isinstance(sums, list) and _sha256(d) in sums

    def check(self) -> None:
        raw, option = self.raw, self.option
        if isinstance(raw, str) and not raw.strip():
            raise ConfigError(f"{option}: empty path; name the file to write")
        p = Path(raw)
        real = resolve_output(p, option)
        if real.is_dir():
            raise ConfigError(f"{option}: {p} is a folder; name the file to write")
        if self.suffix and p.suffix.lower() != self.suffix:
            raise ConfigError(f"{option} {p}: must end in {self.suffix}")
        if real.parent == Path(real.anchor):
            raise ConfigError(f"{option}: refusing to write into the root folder "
                              f"{real.parent}; choose a file in a folder")
        anc = _nearest_existing(real.parent)
        if not anc.is_dir():
            raise ConfigError(f"{option}: {anc} is not a folder, cannot create {p}")
        _probe(anc, option)
        self.path, self.real = p, real
        doc = self._doc()
        for n in self.names:
            d = real.parent / n
            if not (d.exists() or d.is_symlink()):
                continue
            hit = _input_at(d, self.inputs)
            if hit is not None:
                raise ConfigError(f"{option}: {p.parent / n} is one of this run's inputs "
                                  f"({hit}); refusing to replace it (choose another name)")
            if d.is_dir() and not d.is_symlink():
                raise ConfigError(f"{option}: {p.parent / n} is a folder; refusing to "
                                  "replace it (choose another name)")
            if not self._owns(doc, n):
                raise ConfigError(
                    f"{option}: {p.parent / n} exists and was not written by `hftc "
                    f"{self.command}` (or was changed since); refusing to replace it "
                    "(choose another name or remove it; nothing was changed)")

    def _previous_files(self) -> list[str]:
        doc = self._doc()
        return [n for n in (doc or {}).get("files", []) if n in self.names]

    def register(self, names, fresh=False) -> None:  # noqa: ARG002 - not for single files
        raise RuntimeError("OutputFile: write into staging, then commit()")

    def commit(self, keep: tuple[str, ...] = ()) -> dict[str, Path]:
        """Move the staged files beside the target; drop own companions not written now."""
        if self._lock_fd is None:
            raise RuntimeError("OutputFile: acquire() before writing")
        stage = self.staging
        names = sorted(e.name for e in os.scandir(stage))
        bad = [n for n in names if n not in self.names or not (stage / n).is_file()]
        if bad:
            raise RuntimeError(f"OutputFile: cannot commit entries {bad}")
        self.check()  # under the lock, just before replacing anything
        doc = self._doc() or {"sha256": {}}
        old = [n for n in self._previous_files() if self._owns(doc, n)]
        new = {n: _sha256(stage / n) for n in names}
        sums = {n: list(doc["sha256"].get(n, [])) + ([new[n]] if n in new else [])
                for n in set(old) | set(new)}
        self._write_group(sorted(set(old) | set(new)), sums, incomplete=True)
        written = {}
        for n in names:
            os.replace(stage / n, self.real.parent / n)
            written[n] = self.file.parent / n
        for n in old:
            if n not in new and n not in keep:
                (self.real.parent / n).unlink(missing_ok=True)
        self._write_group(sorted(new), {n: [h] for n, h in new.items()})
        shutil.rmtree(stage, ignore_errors=True)
        self._staging = None
        self._finished = True
        return written

    def _write_group(self, names: list[str], sums: dict, incomplete: bool = False) -> None:
        doc = {
            "tool": MANIFEST_TOOL,
            "format": 2,
            "command": self.command,
            "files": names,
            "sha256": sums,
            "written_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "note": "written by hydraulic_ftc; the next run of the same command replaces these "
                    "files only while they are unchanged (same SHA-256)",
        }
        if incomplete:
            doc["incomplete"] = True
        _write_json(self._manifest_path(), doc)


def write_files(out: str | Path, command: str, files: dict, keep: tuple[str, ...] = (),
                folder: OutputFolder | None = None) -> dict[str, Path]:
    """Write ``files`` (name -> str | bytes | callable(path)) through an OutputFolder.

    With ``folder`` (already acquired) it is used as is; else one is acquired for ``out``.
    """
    own = folder is None
    f = folder or OutputFolder(out, command).acquire()
    try:
        for name, content in files.items():
            p = f.staging / name
            if callable(content):
                content(p)
            elif isinstance(content, bytes):
                p.write_bytes(content)
            else:
                p.write_text(content, encoding="utf-8")
        return f.commit(keep=keep)
    finally:
        if own:
            f.release()
