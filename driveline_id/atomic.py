"""Output safety: every output file appears whole or not at all, and never replaces an input.

All files drvid writes go through :func:`atomic_write`, which

* refuses a path that is one of the command's inputs (the same file, also
  through another name or a hard link), that exists and is not a regular file
  (a directory, a device such as ``/dev/full``, a FIFO), or whose folder is not
  writable;
* writes a temporary file next to the target, checks that the write and the
  flush to disk succeeded, and only then renames it over the target, so the old
  file is kept whenever anything fails;
* removes its temporary file on any failure, and the stale temporary files of
  an earlier run that was killed between write and rename (they carry the
  writer's process id in their name).

Inputs are known in two ways: a command names them to :func:`check_outputs`
before it starts working (so a bad ``--out`` is refused at once), and the
readers (:func:`~driveline_id.logs.read_log`, :func:`~driveline_id.params.read_params`,
:func:`~driveline_id.logs.read_column_map`) register every file they read with
:func:`note_input` while an :func:`input_scope` is open (the command line opens
one per command).
"""

from __future__ import annotations

import contextlib
import errno
import os
import stat
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

from .errors import InputError, UsageError

#: a temporary file older than this [s] is stale whoever made it
STALE_TMP_SECONDS = 3600.0

_scopes: list[dict[tuple[int, int], str]] = []


@contextlib.contextmanager
def input_scope() -> Iterator[None]:
    """Within this context every file read by a reader is an input no write may replace."""
    _scopes.append({})
    try:
        yield
    finally:
        _scopes.pop()


def note_input(path: str | os.PathLike[str]) -> None:
    """Register ``path`` as an input of the current command (no-op outside a scope)."""
    if not _scopes:
        return
    try:
        st = os.stat(path)
    except OSError:
        return
    _scopes[-1].setdefault((st.st_dev, st.st_ino), str(path))


def _registered(st: os.stat_result) -> str | None:
    key = (st.st_dev, st.st_ino)
    for scope in reversed(_scopes):
        if key in scope:
            return scope[key]
    return None


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def check_output(path: str | os.PathLike[str], inputs: Iterable[str | os.PathLike[str]] = (),
                 option: str | None = None) -> None:
    """Refuse an output ``path`` that would destroy data or cannot be written.

    Parameters
    ----------
    path
        The file to be written.
    inputs
        Files the command reads (besides those registered with :func:`note_input`).
    option
        How the user named the output (``--out``), for the message.

    Raises
    ------
    UsageError
        ``path`` is one of the inputs, or exists and is not a regular file.
    InputError
        The folder that would hold ``path`` (or its nearest existing parent) is
        not writable.
    """
    target = Path(path)
    label = f"{option} {target}" if option else str(target)
    try:
        st = os.stat(target)
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise InputError(f"cannot write {label}: {exc.strerror or exc}") from None
    if st is not None:
        if not stat.S_ISREG(st.st_mode):
            raise UsageError(
                f"{label} is {_kind(st.st_mode)}, not a regular file; drvid replaces an "
                f"output file as a whole, so give the name of a (new or existing) file"
            )
        same = _registered(st)
        if same is None:
            for inp in inputs:
                try:
                    s2 = os.stat(inp)
                except OSError:
                    continue
                if (s2.st_dev, s2.st_ino) == (st.st_dev, st.st_ino):
                    same = str(inp)
                    break
        if same is not None:
            what = (f"the same file as the input {same}" if same != str(target)
                    else "also an input of this command")
            raise UsageError(
                f"{label} is {what}: writing it would replace the input. Choose another "
                f"output name (nothing was written)"
            )
    parent = target.parent if str(target.parent) else Path(".")
    existing = parent
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if existing.is_dir() and not os.access(existing, os.W_OK | os.X_OK):
        raise InputError(f"cannot write {label}: directory {existing} is not writable")
    if existing.exists() and not existing.is_dir():
        raise InputError(f"cannot write {label}: {existing} is not a directory")


def check_outputs(outputs: Iterable[tuple[str, str | os.PathLike[str] | None]],
                  inputs: Iterable[str | os.PathLike[str] | None] = ()) -> None:
    """Check the outputs ``(option, path)`` of a command against its ``inputs`` and
    against each other, before any work is done (see :func:`check_output`), and
    remove the stale temporaries a killed run left beside them.

    Raises
    ------
    UsageError
        An output is an input, is not a regular file, or two outputs are the same file.
    InputError
        An output folder is not writable.
    """
    ins = [str(p) for p in inputs if p]
    for p in ins:
        note_input(p)
    seen: dict[object, str] = {}
    for option, path in outputs:
        if not path:
            continue
        check_output(path, ins, option)
        folder = Path(path).parent if str(Path(path).parent) else Path(".")
        clean_stale_temporaries(folder, Path(path).name)
        try:
            st = os.stat(path)
            key: object = (st.st_dev, st.st_ino)
        except OSError:
            key = os.path.realpath(path)
        if key in seen:
            raise UsageError(f"{option} {path} and {seen[key]} name the same file; give "
                             f"each output its own name")
        seen[key] = f"{option} {path}"


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OSError:
        return False
    return True


def clean_stale_temporaries(folder: str | os.PathLike[str], name: str) -> list[str]:
    """Remove the temporary files of ``name`` in ``folder`` that a killed run left.

    A temporary file is ``.NAME.PID.XXXXXXXX.tmp``; it is stale when the process
    PID is gone or the file is older than :data:`STALE_TMP_SECONDS` (also one
    without a PID, from an older drvid). Returns the names removed.
    """
    prefix, removed = f".{name}.", []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    now = time.time()
    for e in entries:
        n = e.name
        if not (n.startswith(prefix) and n.endswith(".tmp")):
            continue
        pid, dot, rand = n[len(prefix):-len(".tmp")].partition(".")
        try:
            old = now - e.stat(follow_symlinks=False).st_mtime > STALE_TMP_SECONDS
        except OSError:
            continue
        dead = bool(dot and rand and pid.isdigit() and not _alive(int(pid)))
        if old or dead:
            with contextlib.suppress(OSError):
                os.unlink(e.path)
                removed.append(n)
    return removed


def atomic_write(path: str | os.PathLike[str], write: Callable[[str], None],
                 make_dirs: bool = False) -> None:
    """Call ``write(tmp)`` on a temporary file next to ``path``, then rename it to ``path``.

    The target is checked first (:func:`check_output`: not an input, a regular
    file if it exists, a writable folder). The temporary file is flushed to
    disk before the rename; a failure of the write, the flush or the rename
    leaves the old ``path`` (if any) as it was and no temporary file. An OS
    error becomes an :class:`~driveline_id.errors.InputError` naming the file.
    With ``make_dirs`` the parent folder is created first. The file gets the
    permissions a plain ``open()`` would give it (0666 less the umask).

    Raises
    ------
    UsageError
        ``path`` is an input of the command or not a regular file.
    InputError
        The folder is missing or not writable, or writing failed (disk full, ...).
    """
    target = Path(path)
    check_output(target)
    parent = target.parent if str(target.parent) else Path(".")
    if make_dirs:
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"cannot write {target}: {exc.strerror or exc}") from None
    if not parent.is_dir():
        raise InputError(f"cannot write {target}: directory {parent} does not exist")
    clean_stale_temporaries(parent, target.name)
    try:
        fd, tmp = tempfile.mkstemp(dir=parent, prefix=f".{target.name}.{os.getpid()}.",
                                   suffix=".tmp")
    except OSError as exc:
        raise InputError(f"cannot write {target}: {exc.strerror or exc}") from None
    os.close(fd)
    kept = "the old file is kept" if target.exists() else "nothing was written"
    try:
        write(tmp)
        if os.path.getsize(tmp) == 0:
            raise OSError(errno.EIO, "nothing was written to the temporary file")
        with open(tmp, "rb+") as fh:      # a full disk may show only at the flush
            os.fsync(fh.fileno())
        umask = os.umask(0)               # mkstemp makes the file private; use open()'s
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        check_output(target)              # nothing became an input or a device meanwhile
        os.replace(tmp, target)
    except OSError as exc:
        raise InputError(f"cannot write {target}: {exc.strerror or exc} ({kept})") from None
    finally:
        if os.path.lexists(tmp):
            with contextlib.suppress(OSError):
                os.unlink(tmp)
    with contextlib.suppress(OSError):   # make the rename itself durable
        dfd = os.open(parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


def atomic_write_text(path: str | os.PathLike[str], text: str, make_dirs: bool = False) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    atomic_write(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"), make_dirs)
