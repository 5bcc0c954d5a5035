"""Atomic file writes: every output file appears whole or not at all.

DESIGN section 2: bad input or a failure never leaves a partial output file.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

from .errors import InputError


def atomic_write(path: str | os.PathLike[str], write: Callable[[str], None],
                 make_dirs: bool = False) -> None:
    """Call ``write(tmp)`` on a temporary file next to ``path``, then rename it to ``path``.

    A failure leaves neither a partial ``path`` nor the temporary file; an OS
    error becomes an :class:`~driveline_id.errors.InputError` naming the file.
    With ``make_dirs`` the parent folder is created first.
    """
    target = Path(path)
    parent = target.parent if str(target.parent) else Path(".")
    if make_dirs:
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"cannot write {target}: {exc.strerror or exc}") from None
    if not parent.is_dir():
        raise InputError(f"cannot write {target}: directory {parent} does not exist")
    try:
        fd, tmp = tempfile.mkstemp(dir=parent, prefix=f".{target.name}.", suffix=".tmp")
    except OSError as exc:
        raise InputError(f"cannot write {target}: {exc.strerror}") from None
    os.close(fd)
    try:
        write(tmp)
        umask = os.umask(0)       # mkstemp makes the file private; use open()'s permissions
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, target)
    except OSError as exc:
        raise InputError(f"cannot write {target}: {exc.strerror or exc}") from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def atomic_write_text(path: str | os.PathLike[str], text: str, make_dirs: bool = False) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    atomic_write(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"), make_dirs)
