"""Writing files so that nothing is ever lost: a temporary file beside the target, then a rename.

Every output goes through ``atomic_path`` (``atomic_write`` opens the file for Python writers; a
program that writes a file by name, ffmpeg, gets the path): the target appears whole or not at
all, and with the permissions a plain ``open(path, "w")`` would give it: an existing target's own
mode, else ``0o666`` less the umask (the temporary file is made ``0o600`` by ``mkstemp``).
"""

from __future__ import annotations

import contextlib
import glob
import os
import stat
import tempfile
import time
from pathlib import Path

from ._errors import IkfitError

# Temporary files are ``.NAME.PID.RANDOM.tmp`` beside the target. A process killed outright
# (SIGKILL, power loss) cannot remove its own; the next write of the same target removes those
# whose process is gone and that were last written before this process started.
_STARTED = time.time()


@contextlib.contextmanager
def atomic_path(path, *, protect: tuple = ()):
    """A temporary file's path beside ``path`` to write; renamed onto ``path`` on success.

    On any exception (Ctrl-C included) the temporary file is removed and ``path`` keeps whatever
    it held before. ``protect`` lists input paths that must never be replaced by this output.
    The file is flushed to disk before the rename and given ``plain_write_mode(path)``.
    """
    with _temporary(path, protect) as (fd, tmp):
        os.close(fd)
        yield tmp


@contextlib.contextmanager
def atomic_write(path, *, mode: str = "w", protect: tuple = (), newline: str | None = "\n"):
    """``atomic_path`` with the temporary file opened in ``mode`` (text: UTF-8, ``newline``)."""
    kwargs = {} if "b" in mode else {"encoding": "utf-8", "newline": newline}
    with _temporary(path, protect) as (fd, tmp), os.fdopen(fd, mode, **kwargs) as f:
        yield f


@contextlib.contextmanager
def _temporary(path, protect):
    """(file descriptor, path) of the temporary file; see ``atomic_path``."""
    path = Path(path)
    for p in protect:
        if p is not None and _same_file(path, Path(p)):
            raise IkfitError(f"output {path} is the input file; choose another output path")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise IkfitError(f"output folder {folder} does not exist", path=path)
    remove_stale_temporaries(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp", dir=folder)
    except OSError as e:
        raise IkfitError(f"cannot write in {folder}: {e.strerror}", path=path) from None
    try:
        yield fd, Path(tmp)
        done = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(done)
        finally:
            os.close(done)
        os.chmod(tmp, plain_write_mode(path))
        os.replace(tmp, path)
    except BaseException as e:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(e, OSError):  # disk full, I/O error, target is a folder ...
            reason = e.strerror or str(e)
            raise IkfitError(f"cannot write: {reason}; nothing written", path=path) from None
        raise


def plain_write_mode(path) -> int:
    """The permission bits ``open(path, "w")`` would leave on ``path``: an existing regular
    file's own, else ``0o666`` less the process's umask."""
    with contextlib.suppress(OSError):
        st = os.stat(path)
        if stat.S_ISREG(st.st_mode):
            return stat.S_IMODE(st.st_mode)
    umask = os.umask(0)  # the only portable way to read it: set, then restore at once
    os.umask(umask)
    return 0o666 & ~umask


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and os.path.samefile(a, b))
    except OSError:
        return False


def remove_stale_temporaries(path) -> list[Path]:
    """Remove the temporary files a killed ikfit left beside ``path``: ``.NAME.PID.*.tmp`` whose
    process no longer runs and that were last modified before this process started (so a
    concurrent writer's file is never touched). Returns what was removed. Not on Windows, where
    no signal-free liveness check exists."""
    if os.name == "nt":
        return []
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    prefix = f".{path.name}."
    removed = []
    for p in folder.glob(glob.escape(prefix) + "*.tmp"):
        pid, _, rest = p.name[len(prefix) : -len(".tmp")].partition(".")
        if not pid.isdigit() or not rest or int(pid) == os.getpid() or _alive(int(pid)):
            continue
        try:
            if p.stat().st_mtime < _STARTED:
                p.unlink()
                removed.append(p)
        except OSError:
            pass
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OSError:
        return True
    return True
