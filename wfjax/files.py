"""Files are written whole: to a temporary file beside the target, then renamed."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path in the target's folder; rename it onto ``path`` on success. An
    OSError names ``path``, never the temporary file (``.name.x8f2k.tmp`` means nothing to a user)."""
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as err:
        raise _naming(err, path) from None
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the file normal permissions
        os.replace(tmp, path)
    except OSError as err:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise _naming(err, path) from None
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _naming(err: OSError, path: Path) -> OSError:
    """``err`` (of the same kind) about ``path``."""
    return type(err)(err.errno, err.strerror or str(err), str(path))


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_text(path, text: str) -> None:
    """Write ``text`` to ``path`` whole."""
    with atomic_path(path) as tmp:
        Path(tmp).write_text(text)


def read_text(path, what: str) -> str:
    """The text of an existing file; ``FileNotFoundError`` naming ``what`` (e.g. "config file")."""
    path = Path(path)
    if not path.is_file():
        kind = "a folder" if path.is_dir() else "not a regular file"
        raise FileNotFoundError(f"{what} not found: {path}" + (f" (it is {kind})" if path.exists() else ""))
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise ValueError(f"{what} {path} is not UTF-8 text ({err.reason} at byte {err.start})") from None


LOCK = ".wfjax.lock"
BACKUP = ".wfjax-previous"


class OutputError(Exception):
    """An output folder that cannot be used (one line for the user); ``exit_code`` 2 for a
    usage problem (not a folder, results already there), 1 for one of the file system."""

    def __init__(self, message: str, exit_code: int = 1):
        super().__init__(message)
        self.exit_code = exit_code


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


class OutputFolder:
    """A command's output folder, used as a transaction (``with OutputFolder(...)``).

    On entry, before any work: the folder is created, probed for writing, locked against a
    second command (``.wfjax.lock`` holds the pid; a lock whose process is gone is taken
    over), and the files ``names`` that would be replaced are refused without ``force`` or,
    with it, set aside in ``.wfjax-previous``. On a clean exit the set-aside files are
    deleted; on any exception (an interrupt, a full disk) the files this command wrote among
    ``names`` are removed and the set-aside ones put back, so the folder holds what it held
    before. The lock is released either way.

    Raises:
        OutputError: not a folder, cannot be created or written, locked by a live command, or
            holds results and ``force`` is not set.
    """

    def __init__(self, path, force: bool, names):
        self.path, self.force, self.names = Path(path), force, list(names)
        self._locked = False

    def __enter__(self) -> Path:
        out = self.path
        if out.exists() and not out.is_dir():
            raise OutputError(f"--out {out} exists and is not a folder", 2)
        try:
            out.mkdir(parents=True, exist_ok=True)
            fd, probe = tempfile.mkstemp(dir=out, prefix=".wfjax-probe.")
            os.close(fd)
            os.unlink(probe)
        except OSError as err:
            raise OutputError(f"cannot write to --out {out}: {err.strerror or err}") from None
        self._lock()
        try:
            backup = out / BACKUP
            if backup.exists():  # left by a run that died hard: those were the results before it
                for item in backup.iterdir():
                    os.replace(item, out / item.name)
                backup.rmdir()
            existing = [n for n in self.names if (out / n).exists()]
            if existing and not self.force:
                raise OutputError(
                    f"{out} already holds results ({', '.join(existing)}); use --force to overwrite", 2
                )
            if existing:
                backup.mkdir()
                for n in existing:
                    os.replace(out / n, backup / n)
        except BaseException:
            self._unlock()
            raise
        return out

    def __exit__(self, kind, value, traceback) -> None:
        out, backup = self.path, self.path / BACKUP
        try:
            if kind is None:
                if backup.exists():
                    for item in backup.iterdir():
                        item.unlink()
                    backup.rmdir()
                return
            for n in self.names:  # what this command wrote before it stopped
                with contextlib.suppress(FileNotFoundError):
                    (out / n).unlink()
            if backup.exists():
                for item in backup.iterdir():
                    os.replace(item, out / item.name)
                backup.rmdir()
        finally:
            self._unlock()

    def _lock(self) -> None:
        lock = self.path / LOCK
        for _ in range(2):
            try:
                fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                try:
                    pid = int(lock.read_text().strip() or 0)
                except (OSError, ValueError):
                    pid = 0
                if pid and pid != os.getpid() and _alive(pid):
                    raise OutputError(f"{self.path} is in use by another wfjax command (pid {pid})") from None
                lock.unlink(missing_ok=True)  # stale: its process is gone
                continue
            with os.fdopen(fd, "w") as f:
                f.write(str(os.getpid()))
            self._locked = True
            return
        raise OutputError(f"could not lock {self.path}")

    def _unlock(self) -> None:
        if self._locked:
            (self.path / LOCK).unlink(missing_ok=True)
            self._locked = False
