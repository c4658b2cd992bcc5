"""Atomic file output: a file is either absent, the old version, or complete.

Every writer here writes to a temporary file in the target's directory and renames it over
the target (``os.replace``, atomic on POSIX and Windows), so an interrupted run never
leaves a half-written file that looks complete.  Errors are :class:`~msmpc.errors.OutputError`
naming the path and what to do.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from .errors import OutputError

__all__ = [
    "atomic_path",
    "atomic_savefig",
    "atomic_write_text",
    "check_writable",
    "suppress_stdout",
]


@contextlib.contextmanager
def suppress_stdout() -> Iterator[None]:
    """Silence file descriptor 1 (C libraries' banners, e.g. HiGHS's) for the block."""
    import sys

    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no real stdout (e.g. an embedding host): nothing to silence
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def check_writable(path: Any, *, directory: bool = False, what: str = "output") -> Path:
    """Validate an output path before a run starts (clear errors instead of late failures).

    Parameters
    ----------
    path : str or Path
        The file (or, with ``directory=True``, the folder) to be written.
    directory : bool
        Whether ``path`` names a folder (created if missing).
    what : str
        How to name the path in messages (e.g. ``"--json"``).
    """
    if path is None or str(path).strip() == "":
        raise OutputError(f"{what}: the path is empty")
    p = Path(path)
    resolved = p.resolve()
    for virtual in VIRTUAL_FILESYSTEMS:
        if resolved == Path(virtual) or Path(virtual) in resolved.parents:
            raise OutputError(
                f"{what}: {p} is under {virtual}, a virtual file system that holds no "
                "results; write to a real directory"
            )
    if directory:
        if p.exists() and not p.is_dir():
            raise OutputError(f"{what}: {p} exists and is not a directory")
        try:
            p.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"{what}: cannot create directory {p}: {exc.strerror}") from exc
        target_dir = p
    else:
        if p.is_dir():
            raise OutputError(f"{what}: {p} is a directory; give a file name")
        if p.exists() and not p.is_file():
            raise OutputError(f"{what}: {p} exists and is not a regular file")
        target_dir = p.parent if str(p.parent) else Path(".")
        try:
            target_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(
                f"{what}: cannot create directory {target_dir}: {exc.strerror}"
            ) from exc
    if not os.access(target_dir, os.W_OK | os.X_OK):
        raise OutputError(f"{what}: directory {target_dir} is not writable")
    return p


#: Kernel file systems no result is ever written to (refused by :func:`check_writable`).
VIRTUAL_FILESYSTEMS = ("/proc", "/sys")


def _umask() -> int:
    """Return the process's umask (read by setting it and putting it back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: Any, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it over ``path``.

    On any exception the temporary file is removed and the target is left untouched.
    """
    target = Path(path)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(
            prefix=f".{target.name}.", suffix=suffix or target.suffix, dir=target.parent
        )
        os.close(fd)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp's 0600 would outlive the rename
    except OSError as exc:
        raise OutputError(f"cannot write {target}: {exc.strerror}") from exc
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.replace(tmp_path, target)
    except OSError as exc:
        raise OutputError(f"cannot write {target}: {exc.strerror}") from exc
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def atomic_write_text(path: Any, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (UTF-8)."""
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
    return Path(path)


def atomic_savefig(fig: Any, path: Any, **kwargs: Any) -> Path:
    """``fig.savefig`` into a temporary file, then rename (format from the suffix)."""
    target = Path(path)
    fmt = kwargs.pop("format", target.suffix.lstrip(".") or "png")
    with atomic_path(target) as tmp:
        fig.savefig(tmp, format=fmt, **kwargs)
    return target
