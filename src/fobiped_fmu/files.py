"""Atomic writes: a file or a folder appears complete at its path or not at all.

Everything is written under a temporary name beside the target (same folder, so the same file
system: the final rename is atomic) and renamed into place; a reader sees the previous version or
the new one, never a partial one. Temporary names are hidden (``.<name>.part-<pid>-<random>``) and
unique, so concurrent writers of one target all succeed (the last rename wins), and they are removed
when the write fails or is interrupted.

    atomic_write_bytes(path, data)       atomic_write_text(path, text)      atomic_copy(src, dst)
    with atomic_path(path) as tmp: ...   # write tmp (any way: a zip file, a builder); renamed on success
    with staging_folder(path) as d: ...  # a scratch folder beside path, removed afterwards
    new_staging_folder(path) -> Path     # the same, removed by the caller
    publish(src, path)                   # src (file or folder, beside path) renamed into place

Only the standard library: every layer may use it.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import tempfile
from pathlib import Path


def _temporary_name(path: Path, kind: str = "part") -> Path:
    return path.with_name(f".{path.name}.{kind}-{os.getpid()}-{secrets.token_hex(4)}")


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
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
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
    """A new, empty, hidden folder beside ``path`` (``.<name>.part-...``); the caller removes it
    or publishes it (:func:`publish`)."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    return Path(tempfile.mkdtemp(prefix=f".{target.name}.part-", dir=target.parent))


@contextlib.contextmanager
def staging_folder(path: str | os.PathLike):
    """:func:`new_staging_folder` as a context: removed on exit with whatever is left in it."""
    d = new_staging_folder(path)
    try:
        yield d
    finally:
        shutil.rmtree(d, ignore_errors=True)


def publish(src: str | os.PathLike, path: str | os.PathLike) -> Path:
    """Rename ``src`` (on the file system of ``path``: beside it, or in a staging folder beside it)
    to ``path``; returns path.

    A file replaces a file in one atomic rename. A folder replaces a folder in two: the previous
    one is moved aside (hidden name), ``src`` is renamed in, the previous one is removed; if the
    second rename fails the previous folder is put back.
    """
    src, target = Path(src), Path(path)
    if not src.is_dir() or not target.exists():
        os.replace(src, target)
        return target
    old = _temporary_name(target, "old")
    os.rename(target, old)
    try:
        os.rename(src, target)
    except BaseException:
        os.rename(old, target)
        raise
    _remove(old)
    return target


__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "atomic_copy", "new_staging_folder",
           "staging_folder", "publish"]
