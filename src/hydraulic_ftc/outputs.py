"""Safe output folders: a command writes only its own files, atomically, one run at a time.

Every command that writes results (``simulate``, ``campaign``, ``tune``, ``linear``) goes
through :class:`OutputFolder`:

* **checked before the run** (:meth:`OutputFolder.check`): the path must not be empty, must
  not name an existing file, and an existing folder must be empty or a previous result of
  the *same* command (it holds the manifest :data:`MANIFEST` written by that command).
  Anything else is refused with a :class:`~hydraulic_ftc.errors.ConfigError` naming the
  option, before any work is done and before anything is written;
* **locked** for the whole run (an ``flock`` on ``.NAME.hftc-lock`` next to the folder), so
  two runs into the same folder cannot mix their files: the second is refused;
* **written atomically**: files are produced in a temporary sibling folder; only when all
  exist are they moved in (each move an atomic ``rename``). Files the previous result of
  the command listed in its manifest but this run did not write (``figure.png`` after a
  ``--no-plot`` rerun) are removed; every other file in the folder is left alone. The
  manifest is replaced last.

Nothing here deletes a file the command did not write itself.
"""

from __future__ import annotations

import datetime as _dt
import errno
import fcntl
import json
import os
import shutil
import tempfile
from pathlib import Path

from hydraulic_ftc.errors import ConfigError

MANIFEST = ".hftc-manifest.json"
MANIFEST_TOOL = "hydraulic_ftc"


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
    """A manifest entry is one plain name inside the folder (no path tricks)."""
    return bool(name) and name not in (".", "..", MANIFEST) and "/" not in name \
        and "\\" not in name and "\0" not in name


def check_output_path(path: str | Path, command: str, option: str = "--out") -> Path:
    """Refuse an output path the command may not write into (see module docstring)."""
    if isinstance(path, str) and not path.strip():
        raise ConfigError(f"{option}: empty path; name an output folder")
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"{option}: {p} exists and is not a folder")
    if p.is_dir():
        try:
            entries = [e.name for e in os.scandir(p)]
        except OSError as e:
            raise ConfigError(f"{option}: cannot read folder {p}: {e.strerror}") from None
        if entries and legacy_files(p, command) is None:
            doc = read_manifest(p)
            if doc is None or doc.get("command") != command:
                what = ("a result of `hftc " + str(doc.get("command")) + "`"
                        if doc is not None else "not a previous result of `hftc " + command + "`")
                raise ConfigError(
                    f"{option}: folder {p} is not empty and is {what}; refusing to write into "
                    "it (choose a new or empty folder; nothing was changed)")
    # the nearest existing ancestor must be a writable folder
    anc = p.absolute()
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise ConfigError(f"{option}: {anc} is not a folder, cannot create {p}")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise ConfigError(f"{option}: no permission to write into {anc}")
    return p


class OutputFolder:
    """The output folder of one command run (use as a context manager).

    ``with OutputFolder(out, "simulate") as folder: ...`` checks and locks at entry;
    write files into :attr:`staging`, then :meth:`commit`. On exit (also on an exception
    or an interrupt) the lock is released and the staging folder removed.
    """

    def __init__(self, path: str | Path, command: str, option: str = "--out"):
        self.path = Path(path) if not isinstance(path, str) or path.strip() else path
        self.raw = path
        self.command = command
        self.option = option
        self._lock_fd: int | None = None
        self._lock_path: Path | None = None
        self._staging: Path | None = None
        self._created: list[Path] = []

    # -- checks and lock -------------------------------------------------------------------
    def check(self) -> None:
        self.path = check_output_path(self.raw, self.command, self.option)

    def _make_parents(self) -> None:
        missing = []
        d = self.path.absolute().parent
        while not d.exists():
            missing.append(d)
            d = d.parent
        for m in reversed(missing):
            m.mkdir()
            self._created.append(m)

    def acquire(self) -> OutputFolder:
        """Check the path and take the lock (raises ConfigError if another run holds it)."""
        self.check()
        self._make_parents()
        lp = self.path.absolute().parent / f".{self.path.absolute().name}.hftc-lock"
        while True:
            fd = os.open(lp, os.O_CREAT | os.O_RDWR, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as e:
                os.close(fd)
                if e.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                    raise ConfigError(
                        f"{self.option}: another hftc run is writing into {self.path} "
                        "right now; wait for it or choose another folder") from None
                raise
            try:  # the file may have been unlinked by the previous holder in between
                same = os.stat(lp).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        self._lock_fd, self._lock_path = fd, lp
        # re-check under the lock: another run may have written into the folder meanwhile
        self.check()
        return self

    def release(self) -> None:
        if self._staging is not None:
            shutil.rmtree(self._staging, ignore_errors=True)
            self._staging = None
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
        """A temporary folder next to the output folder (same file system: atomic moves)."""
        if self._lock_fd is None:
            raise RuntimeError("OutputFolder: acquire() before writing")
        if self._staging is None:
            self._staging = Path(tempfile.mkdtemp(
                prefix=f".tmp-{self.path.absolute().name}-", dir=self.path.absolute().parent))
        return self._staging

    def _previous_files(self) -> list[str]:
        doc = read_manifest(self.path) if self.path.is_dir() else None
        if doc is None and self.path.is_dir():
            return legacy_files(self.path, self.command) or []
        if doc is None or doc.get("command") != self.command:
            return []
        return [n for n in doc["files"] if _own_name(n)]

    def _write_manifest(self, names: list[str]) -> None:
        doc = {
            "tool": MANIFEST_TOOL,
            "command": self.command,
            "files": sorted(set(names)),
            "written_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "note": "written by hydraulic_ftc; the files listed are replaced by the next run "
                    "of the same command into this folder, other files are left alone",
        }
        fd, tmp = tempfile.mkstemp(prefix=".tmp-manifest-", dir=self.path)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                json.dump(doc, fh, indent=2)
            os.replace(tmp, self.path / MANIFEST)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    def register(self, names: list[str]) -> None:
        """Create the folder (if needed) and list ``names`` as own files before writing them
        directly (a checkpoint updated during a run)."""
        if self._lock_fd is None:
            raise RuntimeError("OutputFolder: acquire() before writing")
        self.path.mkdir(exist_ok=True)
        self._created = []  # the folder now holds a result: keep its parents
        self._write_manifest(self._previous_files() + list(names))

    def commit(self, keep: tuple[str, ...] = ()) -> dict[str, Path]:
        """Move every entry of :attr:`staging` into the folder; drop stale own entries.

        ``keep``: own entries written directly into the folder (e.g. ``checkpoint.pkl``)
        that stay listed although they are not in the staging folder.
        """
        if self._lock_fd is None:
            raise RuntimeError("OutputFolder: acquire() before writing")
        stage = self.staging
        names = sorted(e.name for e in os.scandir(stage))
        bad = [n for n in names if not _own_name(n)]
        if bad:
            raise RuntimeError(f"OutputFolder: cannot commit entries {bad}")
        old = self._previous_files()
        for n in names:  # before moving anything: never replace what we did not write
            dest = self.path / n
            if (dest.exists() or dest.is_symlink()) and n not in old:
                raise ConfigError(f"{self.option}: {dest} exists but was not written by "
                                  f"`hftc {self.command}`; refusing to replace it")
        self.path.mkdir(exist_ok=True)
        self._created = []
        trash = stage / ".old"
        trash.mkdir()
        written = {}
        for n in names:
            dest = self.path / n
            src = stage / n
            if dest.is_dir() and not dest.is_symlink():
                os.replace(dest, trash / n)  # our own previous folder: swap it out
            os.replace(src, dest)
            written[n] = dest
        for n in old:
            if n in written or n in keep:
                continue
            dest = self.path / n
            if dest.is_dir() and not dest.is_symlink():
                os.replace(dest, trash / n)
            else:
                dest.unlink(missing_ok=True)
        self._write_manifest(names + [k for k in keep if (self.path / k).exists()])
        shutil.rmtree(stage, ignore_errors=True)
        self._staging = None
        return written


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
