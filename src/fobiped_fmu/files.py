"""Atomic writes: a file or a folder appears complete at its path or not at all.

Everything is written under a temporary name beside the target (same folder, so the same file
system: the final rename is atomic) and renamed into place; a reader sees the previous version or
the new one, never a partial one. Temporary names are hidden (``.<name>.part-<pid>-<random>``) and
unique, so concurrent writers of one target all succeed (the last rename wins), and they are removed
when the write fails or is interrupted. Those of a process that was killed (SIGKILL, power loss)
are removed by the next write into the same folder: every temporary name carries its writer's pid,
and only those whose process is no longer alive are removed (:func:`remove_stale`).

A target that is a symbolic link keeps its link: what is replaced is the file or folder it points
to (the temporary name is beside that, on its file system), never the link itself.

    atomic_write_bytes(path, data)       atomic_write_text(path, text)      atomic_copy(src, dst)
    with atomic_path(path) as tmp: ...   # write tmp (any way: a zip file, a builder); renamed on success
    with staging_folder(path) as d: ...  # a scratch folder beside path, removed afterwards
    new_staging_folder(path) -> Path     # the same, removed by the caller
    publish(src, path)                   # src (file or folder, beside path) renamed into place
    remove_stale(folder)                 # the temporary names of dead processes in folder removed

Only the standard library: every layer may use it.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import secrets
import shutil
import sys
from pathlib import Path


#: a temporary name of this module: ``.<name>.<part|old>-<pid>-<random>``
_TEMPORARY = re.compile(r"^\..+\.(?:part|old)-(\d+)-[A-Za-z0-9_]{8}$")


def _temporary_name(path: Path, kind: str = "part") -> Path:
    return path.with_name(f".{path.name}.{kind}-{os.getpid()}-{secrets.token_hex(4)}")


def _real(path: str | os.PathLike) -> Path:
    """``path``, or what it points to when it is a symbolic link (followed to the end; a dangling
    link gives the path it names): the thing a write replaces."""
    p = Path(path)
    return Path(os.path.realpath(p)) if p.is_symlink() else p


def _alive(pid: int) -> bool:
    """Whether a process with this pid exists on this machine (another user's counts as alive)."""
    if pid <= 0:
        return True   # not a pid of ours: leave it
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):   # another user's process; a number no pid can be
        return True
    return True


def remove_stale(folder: str | os.PathLike) -> list[Path]:
    """Remove the temporary names (``.<name>.part-<pid>-<random>``, ``.<name>.old-<pid>-...``) in
    ``folder`` whose pid is not a live process (a writer that was killed); never those of a live one,
    nor anything else. Returns what was removed; a folder that cannot be listed: nothing."""
    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    me = os.getpid()
    for e in entries:
        m = _TEMPORARY.match(e.name)
        if not m or int(m.group(1)) == me or _alive(int(m.group(1))):
            continue
        _remove(Path(e.path))
        removed.append(Path(e.path))
    return removed


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """A fresh temporary path beside ``path`` (nothing created there) for the caller to write; on
    a normal exit it is renamed to ``path``; whatever is left under it is removed in any case.
    The parent folder is created when missing."""
    target = _real(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    remove_stale(target.parent)
    tmp = _temporary_name(target)
    try:
        yield tmp
        os.replace(tmp, target)
    finally:
        _remove(tmp)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path."""
    with atomic_path(path) as tmp:
        with open(tmp, "xb") as fh:   # "x": the name is ours alone; mode from the umask as for open()
            fh.write(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically; returns the path."""
    return atomic_write_bytes(path, text.encode(encoding))


def atomic_copy(src: str | os.PathLike, dst: str | os.PathLike) -> Path:
    """Copy the file ``src`` to ``dst`` atomically (content only, as shutil.copyfile); returns dst."""
    with atomic_path(dst) as tmp:
        shutil.copyfile(src, tmp)
    return Path(dst)


def new_staging_folder(path: str | os.PathLike) -> Path:
    """A new, empty, hidden folder beside ``path`` (``.<name>.part-<pid>-...``; beside what it points
    to when it is a symbolic link); the caller removes it or publishes it (:func:`publish`). The
    temporary names of dead processes in that folder are removed first (:func:`remove_stale`)."""
    target = _real(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    remove_stale(target.parent)
    while True:
        d = _temporary_name(target)
        try:
            d.mkdir(mode=0o777)   # as mkdir(1): the mode from the umask (results are not secrets)
            return d
        except FileExistsError:   # pragma: no cover - 32 random bits taken
            continue


@contextlib.contextmanager
def staging_folder(path: str | os.PathLike):
    """:func:`new_staging_folder` as a context: removed on exit with whatever is left in it."""
    d = new_staging_folder(path)
    try:
        yield d
    finally:
        shutil.rmtree(d, ignore_errors=True)


#: a folder name that is safe to derive from a user's value (a scenario's or study's ``name``)
FOLDER_NAME_MAX = 100
_FOLDER_NAME = re.compile(r"[A-Za-z0-9_.-]{1,%d}" % FOLDER_NAME_MAX)


def folder_name_problem(name) -> str | None:
    """Why ``name`` is not a safe folder name (letters, digits, ``_ - .``, 1 to FOLDER_NAME_MAX
    characters, not ``.`` or ``..``: no separator, no control character, nothing outside its parent),
    or None when it is one."""
    if not isinstance(name, str) or not name:
        return f"a non-empty string is required, got {name!r}"[:200]
    if not _FOLDER_NAME.fullmatch(name) or name in (".", ".."):
        shown = repr(name) if len(name) <= 80 else repr(name[:77]) + "..."
        return (f"{shown} is not a safe folder name (letters, digits, '_', '-', '.'; 1 to {FOLDER_NAME_MAX} "
                "characters; not '.' or '..')")
    return None


def _exchange(a: Path, b: Path) -> bool:
    """Swap the entries ``a`` and ``b`` (same file system) in one atomic step: Linux renameat2 with
    RENAME_EXCHANGE. False where that is not available (another system, an old kernel or C library, a
    file system without it); nothing has changed then."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    at_fdcwd, rename_exchange = -100, 2
    if fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EPERM):
        return False
    raise OSError(err, os.strerror(err), str(b))


def publish(src: str | os.PathLike, path: str | os.PathLike) -> Path:
    """Rename ``src`` (on the file system of ``path``: beside it, or in a staging folder beside it)
    to ``path``; returns path. A symbolic link ``path`` keeps its link: what it points to is replaced.

    A file replaces a file in one atomic rename. A folder replaces a folder in one atomic exchange
    of the two (Linux); elsewhere in two renames: the previous one is moved aside (hidden name),
    ``src`` is renamed in (if that fails the previous folder is put back). The previous folder is
    then removed.
    """
    src, target = Path(src), _real(path)
    if not src.is_dir() or not target.exists():
        os.replace(src, target)
        return Path(path)
    if _exchange(src, target):   # src now holds the previous folder
        _remove(src)
        return Path(path)
    old = _temporary_name(target, "old")
    os.rename(target, old)
    try:
        os.rename(src, target)
    except BaseException:
        os.rename(old, target)
        raise
    _remove(old)
    return Path(path)


__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "atomic_copy", "new_staging_folder",
           "staging_folder", "publish", "remove_stale", "folder_name_problem", "FOLDER_NAME_MAX"]
