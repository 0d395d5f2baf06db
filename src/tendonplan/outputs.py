"""All-or-nothing output folders: a command's files from one run, or the previous set intact.

A command that writes several files writes them into a staging folder beside the target
(`PARENT/.NAME.partial`), then swaps the staging folder with the target in one atomic
`renameat2(RENAME_EXCHANGE)` (two renames with a recoverable gap where the file system has no
exchange), then deletes the old set. A kill at any moment leaves either the old set or the new
one under NAME, never a mix.

A folder tendonplan wrote carries a manifest, `.tendonplan.json`: the kind of result (`scene`,
`urdf`, `workspace`, ...), its subject (the scene's or the robot's name) and the files. An
existing folder is replaced only if it holds the same kind and subject, or nothing but names
this kind writes; anything else is refused before any work, so a user's folder is never mixed
with or overwritten by a result.

Work that resumes (the workspace chunks) keeps its checkpoint in the staging folder: a failed or
interrupted run leaves the staging folder holding only the checkpoint; the next run with the
same arguments resumes from it, and the checkpoint goes after the new set is in place.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fnmatch
import json
import os
import shutil
from collections.abc import Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from tendonplan.errors import UserInputError

MANIFEST = ".tendonplan.json"
STAGING_SUFFIX = ".partial"
OLD_SUFFIX = ".old"


class OutputError(UserInputError):
    """An output folder cannot be used: not a folder, not writable, or holding something else."""


@dataclass
class OutputSet:
    """The set of files one run writes into `path`, all or nothing.

    `kind` and `subject` identify the result; `names` are the file patterns (fnmatch) this kind
    may write, used to accept a folder written before manifests existed; `keep_on_failure`
    names staging entries (checkpoints) that survive a failed or interrupted run.
    """

    path: Path
    kind: str
    subject: str
    names: Collection[str] = ()
    keep_on_failure: Collection[str] = ()
    files: list[Path] = field(default_factory=list, init=False)  # final paths, after commit
    _created: list[Path] = field(default_factory=list, init=False, repr=False)

    @property
    def staging(self) -> Path:
        return self.path.parent / f".{self.path.name}{STAGING_SUFFIX}"

    @property
    def old(self) -> Path:
        return self.path.parent / f".{self.path.name}{OLD_SUFFIX}"

    # --- before the work --------------------------------------------------------------------

    def prepare(self) -> Path:
        """Check the target, create the staging folder; return it. Nothing is changed at `path`."""
        self.path = Path(os.path.abspath(self.path))
        if self.path.parent == self.path:
            raise OutputError(f"-o {self.path}: cannot write results into the file-system root")
        self._recover()
        self._check_target()
        self._make_parents()
        try:
            self.staging.mkdir(exist_ok=True)
            probe = self.staging / ".write-test"
            probe.write_bytes(b"")
            probe.unlink()
        except OSError as exc:
            self._remove_created()
            raise OutputError(f"-o {self.path}: cannot write there ({exc.strerror or exc})") from None
        self._clear_staging(keep=self.keep_on_failure)
        return self.staging

    def _recover(self) -> None:
        """Finish a swap that a kill interrupted between its two renames (no-exchange file systems)."""
        if not self.path.exists() and self.old.is_dir():
            os.rename(self.old, self.path)
        elif self.old.exists():
            shutil.rmtree(self.old, ignore_errors=True)

    def _check_target(self) -> None:
        if not self.path.exists():
            return
        if not self.path.is_dir():
            raise OutputError(f"-o {self.path}: is a file, not a folder")
        manifest = read_manifest(self.path)
        if manifest is not None:
            kind, subject = manifest.get("kind"), manifest.get("subject")
            if (kind, subject) != (self.kind, self.subject):
                raise OutputError(
                    f"-o {self.path}: holds a {kind} result of {subject!r}, not a {self.kind} result "
                    f"of {self.subject!r}; remove it or choose another folder")
            return
        foreign = sorted(p.name for p in self.path.iterdir() if not self._ours(p.name))
        if foreign:
            shown = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
            raise OutputError(
                f"-o {self.path}: holds files that are not a {self.kind} result ({shown}); "
                f"remove them or choose another folder")

    def _ours(self, name: str) -> bool:
        return any(fnmatch.fnmatchcase(name, pattern) for pattern in self.names)

    def _make_parents(self) -> None:
        missing = []
        for parent in self.path.parents:
            if parent.exists():
                break
            missing.append(parent)
        for parent in reversed(missing):
            try:
                parent.mkdir()
            except OSError as exc:
                self._remove_created()
                raise OutputError(f"-o {self.path}: cannot create {parent} "
                                  f"({exc.strerror or exc})") from None
            self._created.append(parent)

    # --- after the work ---------------------------------------------------------------------

    def commit(self) -> list[Path]:
        """Put the staged set in place of `path` in one step; return the files (final paths)."""
        files = sorted(p.relative_to(self.staging) for p in self.staging.rglob("*")
                       if p.is_file() and p.relative_to(self.staging).parts[0] not in self.keep_on_failure)
        manifest = {"kind": self.kind, "subject": self.subject, "files": [str(f) for f in files]}
        (self.staging / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
        _fsync([self.staging / f for f in files] + [self.staging / MANIFEST])
        if self.path.exists():
            _swap(self.staging, self.path, self.old)
            shutil.rmtree(self.staging, ignore_errors=True)  # the old set, after the swap
        else:
            os.rename(self.staging, self.path)
        for name in self.keep_on_failure:  # checkpoints go only once the results are in place
            _remove(self.path / name)
        self._created.clear()
        self.files = [self.path / f for f in files]
        return self.files

    def abort(self) -> None:
        """Leave `path` as it was: drop staged results, keep only checkpoints, remove new folders."""
        if self.staging.exists():
            self._clear_staging(keep=self.keep_on_failure)
            if not any(self.staging.iterdir()):
                self.staging.rmdir()
        if not self.staging.exists():
            self._remove_created()

    def _clear_staging(self, keep: Collection[str]) -> None:
        for entry in list(self.staging.iterdir()):
            if entry.name not in keep:
                _remove(entry)

    def _remove_created(self) -> None:
        for parent in reversed(self._created):
            with contextlib.suppress(OSError):
                parent.rmdir()  # only if still empty
        self._created.clear()


@contextlib.contextmanager
def output_set(path: str | Path, kind: str, subject: str, names: Collection[str] = (),
               keep_on_failure: Collection[str] = ()) -> Iterator[OutputSet]:
    """Yield the set; write into its `staging` folder; on success that replaces `path` whole.

    On any exception (an interrupt included) `path` is left as it was and no new folder stays
    behind, except a staging folder holding the `keep_on_failure` checkpoints.
    """
    out = OutputSet(Path(path), kind, subject, names, keep_on_failure)
    out.prepare()
    try:
        yield out
    except BaseException:
        out.abort()
        raise
    out.commit()


def read_manifest(path: Path) -> dict[str, object] | None:
    """The manifest of a folder tendonplan wrote, or None."""
    try:
        data = json.loads((path / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _remove(entry: Path) -> None:
    if entry.is_dir() and not entry.is_symlink():
        shutil.rmtree(entry, ignore_errors=True)
    else:
        entry.unlink(missing_ok=True)


def _fsync(files: list[Path]) -> None:
    """Flush the staged files, so the swap never publishes a set whose data is still in flight."""
    for p in files:
        fd = os.open(p, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


_AT_FDCWD = -100
_RENAME_EXCHANGE = 2


def _swap(new: Path, target: Path, old: Path) -> None:
    """Exchange `new` and `target` atomically; fall back to two renames (recovered by prepare)."""
    libc = ctypes.CDLL(None, use_errno=True)
    renameat2 = getattr(libc, "renameat2", None)
    if renameat2 is not None:
        if renameat2(_AT_FDCWD, os.fsencode(new), _AT_FDCWD, os.fsencode(target), _RENAME_EXCHANGE) == 0:
            return
        err = ctypes.get_errno()
        if err not in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP):
            raise OSError(err, os.strerror(err), str(target))
    os.rename(target, old)
    os.rename(new, target)
    os.rename(old, new)  # so the caller deletes the old set where it expects it
