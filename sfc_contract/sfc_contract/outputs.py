"""Output files and directories of the commands: never replaced without ``--force``, written under
a temporary name next to the target and renamed into place at the end, so that a failed or
interrupted command (disk full, read-only directory, Ctrl-C) leaves nothing at the output path.

    with atomic_file(args.output, force=args.force) as tmp:      # tmp: a Path beside the output
        write(tmp)
    with staged_directory(out_dir, force=args.force) as tmp:     # a directory built in tmp
        ...

Problems are :class:`OutputError` (an OSError): one line ``<output path>: <problem>``, naming the
output the user asked for, not the temporary name.
"""
from __future__ import annotations

import errno
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator, Optional


class OutputError(OSError):
    """An output cannot be written; ``str()`` is ``<path>: <problem>``."""

    def __init__(self, path, problem: str, errno_: Optional[int] = None):
        super().__init__(f"{path}: {problem}")
        self.path = str(path)
        self.problem = problem
        if errno_ is not None:
            self.errno = errno_

    def __str__(self) -> str:
        return self.args[0]


def os_problem(exc: OSError) -> str:
    """The operating system's words for a failed file operation (e.g. 'No space left on device')."""
    return exc.strerror or str(exc)


_problem = os_problem


def describe(exc: OSError, tmp: Path, final: Path) -> OutputError:
    """The OutputError for ``exc`` raised while writing ``tmp`` on behalf of ``final``."""
    if isinstance(exc, OutputError):
        return exc
    name = exc.filename
    where = final
    if name is not None and str(name) != str(tmp):
        name = str(name)
        where = Path(str(final) + name[len(str(tmp)):]) if name.startswith(str(tmp)) else Path(name)
    return OutputError(where, f"cannot write ({_problem(exc)})", exc.errno)


def check_new_file(path, force: bool = False) -> Path:
    """``path`` may become an output file: not a directory, not existing unless ``force``, its
    parent (if it exists) a directory. Raises OutputError."""
    p = Path(path)
    if p.is_dir():
        raise OutputError(p, "is a directory")
    if p.exists() and not p.is_file():      # a device, a FIFO: never replaced by a rename
        raise OutputError(p, "exists and is not a regular file")
    if (p.exists() or p.is_symlink()) and not force:
        raise OutputError(p, "exists (pass --force to replace it)", errno.EEXIST)
    _check_parent(p)
    return p


def _check_parent(p: Path) -> None:
    for parent in p.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise OutputError(p, f"{parent} is not a directory", errno.ENOTDIR)
            if not os.access(parent, os.W_OK | os.X_OK):
                raise OutputError(p, f"directory {parent} is not writable", errno.EACCES)
            break


def _make_parent(p: Path) -> None:
    try:
        p.absolute().parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(exc.filename or p.parent, f"cannot create the directory "
                                                    f"({_problem(exc)})", exc.errno) from None


def _publish_file(tmp: Path, p: Path, force: bool) -> None:
    if force:
        os.replace(tmp, p)
        return
    try:                               # link + unlink: refuses a file that appeared meanwhile
        os.link(tmp, p)
    except FileExistsError:
        raise OutputError(p, "exists (pass --force to replace it)", errno.EEXIST) from None
    except OSError:                    # no hard links on this file system
        if p.exists():
            raise OutputError(p, "exists (pass --force to replace it)", errno.EEXIST) from None
        os.replace(tmp, p)
        return
    tmp.unlink()


@contextmanager
def _removed_on_failure(tmp: Path, p: Path) -> Iterator[None]:
    """``tmp`` (the staged file or directory of ``p``) removed on any failure or interruption; an
    OSError becomes ``p``'s OutputError (:func:`describe`)."""
    try:
        yield
    except OSError as exc:
        _remove(tmp)
        raise describe(exc, tmp, p) from None
    except BaseException:
        _remove(tmp)
        raise


@contextmanager
def atomic_file(path, force: bool = False, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it to ``path`` (an existing one
    is replaced only with ``force``), on any failure or interruption remove it. ``suffix`` ends
    the temporary name (for writers that insist on an extension, e.g. numpy's ``.npz``)."""
    p = check_new_file(path, force)
    _make_parent(p)
    tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp{suffix}")
    with _removed_on_failure(tmp, p):
        yield tmp
        _publish_file(tmp, p, force)


def check_new_directory(path, force: bool = False,
                        replaceable: Optional[Callable[[Path], bool]] = None) -> Path:
    """``path`` may become an output directory: absent, empty, ``replaceable(path)`` or ``force``
    (then it is replaced). Raises OutputError."""
    p = Path(path)
    if p.exists() or p.is_symlink():
        if not p.is_dir():
            raise OutputError(p, "exists and is not a directory", errno.ENOTDIR)
        try:
            empty = not any(p.iterdir())
        except OSError as exc:
            raise OutputError(p, f"cannot read ({_problem(exc)})", exc.errno) from None
        if not empty and not force and not (replaceable is not None and replaceable(p)):
            raise OutputError(p, "exists and is not empty (pass --force to replace it)",
                              errno.EEXIST)
    _check_parent(p)
    return p


@contextmanager
def staged_directory(path, force: bool = False,
                     replaceable: Optional[Callable[[Path], bool]] = None) -> Iterator[Path]:
    """Yield a fresh temporary directory beside ``path``; on success it becomes ``path`` (an
    existing one, see :func:`check_new_directory`, is replaced), on any failure or interruption
    it is removed and ``path`` is as before."""
    p = check_new_directory(path, force, replaceable)
    _make_parent(p)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.absolute().parent))
    except OSError as exc:
        raise OutputError(p, f"cannot write ({_problem(exc)})", exc.errno) from None
    with _removed_on_failure(tmp, p):
        yield tmp
        if p.exists():
            old = p.with_name(f".{p.name}.{os.getpid()}.old")
            os.rename(p, old)
            os.rename(tmp, p)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, p)


def _remove(tmp: Path) -> None:
    try:
        if tmp.is_dir() and not tmp.is_symlink():
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            tmp.unlink(missing_ok=True)
    except OSError:
        pass
