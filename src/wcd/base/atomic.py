"""Atomic writes: a reader, or a restart after a crash, sees the old content or the new, never a mix.

Files (`atomic_write`, `atomic_write_json`, `atomic_write_with`): the content goes
to a temporary file in the target's folder, which is flushed and fsynced, renamed over the target
(`os.replace`: atomic on POSIX within one file system, hence the same folder) and then the folder
is fsynced. So:

- at every instant the target is either the complete old file (or absent) or the complete new
  one, whether the writer returns, raises, or is killed;
- once the call returns, the new content and its name survive a power cut (without the file's
  fsync the rename can reach the disk before the data, leaving an empty or torn file; without
  the folder's fsync the rename itself can be lost);
- on an exception the temporary file is removed and the target is untouched.

Folders (`atomic_create_folder`): several files that belong together (a training step's weights,
optimizer state and metadata) are written into a temporary folder beside the target, fsynced, and
renamed into place, so the folder is absent or complete. Such a folder is written once and never
replaced: what changes is a small file that names it (an atomic file write), which is why no
folder swap is needed.

Temporaries are named ``.<target name>.<pid>.<8 hex digits>.tmp``. A writer that is killed
leaves its temporary behind (nothing can delete it), and `remove_stale_temporaries` deletes those
whose process no longer exists.

Symbolic links are followed: the file they point to is replaced, not the link.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import secrets
import shutil
import stat
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

PathLike = str | os.PathLike[str]

_TEMP_NAME = re.compile(r"\.(?P<name>.+)\.(?P<pid>[0-9]+)\.[0-9a-f]{8}\.tmp")
"""The names `_temp_path` gives (and the only names `remove_stale_temporaries` touches)."""


# ---------------------------------------------------------------------------------- durability
def fsync_file(path: PathLike) -> None:
    """Flush a file's data to the disk (any descriptor's fsync covers every write to the file)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_folder(path: PathLike) -> None:
    """Flush a folder's entries to the disk: makes the creations, renames and removals in it durable."""
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def make_folders(path: PathLike) -> Path:
    """Create `path` and its missing parents, each new folder made durable in its parent."""
    path = Path(path)
    missing = []
    probe = path
    while not probe.is_dir() and probe.parent != probe:
        missing.append(probe)
        probe = probe.parent
    for folder in reversed(missing):
        try:
            os.mkdir(folder)
        except FileExistsError:  # made by another process meanwhile, or a file in the way
            if not folder.is_dir():
                raise
        fsync_folder(folder.parent)
    return path


# ---------------------------------------------------------------------------------- temporaries
def _temp_path(target: Path) -> Path:
    """A fresh name beside `target`; the pid lets a cleaner tell a dead writer's debris from a
    save in progress, the random part keeps concurrent writers (threads too) apart."""
    return target.with_name(f".{target.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")


def _create_temp_file(target: Path) -> Path:
    """Create an empty temporary file beside `target` exclusively (never someone else's)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)
    for _ in range(16):
        tmp = _temp_path(target)
        try:
            fd = os.open(tmp, flags, 0o666)  # the umask applies, as for an ordinary open
        except FileExistsError:
            continue
        os.close(fd)
        return tmp
    raise FileExistsError(f"no free temporary name beside {target}")


def _create_temp_folder(target: Path) -> Path:
    """Create an empty temporary folder beside `target` exclusively."""
    for _ in range(16):
        tmp = _temp_path(target)
        try:
            os.mkdir(tmp)
        except FileExistsError:
            continue
        return tmp
    raise FileExistsError(f"no free temporary name beside {target}")


def _remove(path: Path) -> None:
    """Delete a file or a whole folder (a link itself, never what it points to)."""
    with contextlib.suppress(FileNotFoundError):
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            path.unlink()


def _keep_mode(target: Path, tmp: Path) -> None:
    """Give the new version the old one's permissions, as an in-place rewrite would keep them."""
    try:
        mode = os.stat(target).st_mode
    except FileNotFoundError:
        return
    os.chmod(tmp, stat.S_IMODE(mode))


def _alive(pid: int) -> bool:
    """Whether a process with this id exists on this machine."""
    if pid <= 0:
        return False
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)  # signal 0 only asks whether the process exists
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # it exists, under another user
    except OverflowError:
        return False
    return True


def remove_stale_temporaries(folder: PathLike) -> list[Path]:
    """Delete the temporaries in `folder` left by writers of this module that died.

    Only names of this module's pattern (``.<name>.<pid>.<8 hex digits>.tmp``) whose process no
    longer exists are touched: a save in progress (its process is alive) keeps its temporary,
    and nothing else in the folder is looked at.

    Liveness is judged on this machine: do not share a folder between writers on several hosts.

    Returns:
        The paths deleted.
    """
    folder = Path(folder)
    try:
        entries = sorted(os.scandir(folder), key=lambda e: e.name)
    except FileNotFoundError:
        return []
    removed: list[Path] = []
    for entry in entries:
        match = _TEMP_NAME.fullmatch(entry.name)
        if match is None or _alive(int(match["pid"])):
            continue
        path = Path(entry.path)
        _remove(path)
        removed.append(path)
    if removed:
        fsync_folder(folder)
    return removed


# ---------------------------------------------------------------------------------- files
def _resolve(path: PathLike) -> Path:
    """The absolute path with symbolic links followed (the rename must land in the real folder)."""
    return Path(os.path.realpath(path))


@contextlib.contextmanager
def _staged_file(path: PathLike) -> Iterator[Path]:
    """Yield a temporary file beside `path`; on success it replaces `path` durably, on an
    exception it is removed."""
    target = _resolve(path)
    make_folders(target.parent)
    tmp = _create_temp_file(target)
    try:
        yield tmp
        fsync_file(tmp)
        _keep_mode(target, tmp)
        os.replace(tmp, target)
    except BaseException:  # Ctrl-C included: leave no debris
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    fsync_folder(target.parent)


def atomic_write_with(path: PathLike, writer: Callable[[Path], object]) -> None:
    """Write `path` atomically through `writer`, which writes the content to the path it is
    given (an empty temporary file beside `path`), e.g.
    ``atomic_write_with(p, lambda tmp: pq.write_table(table, tmp))``.

    The writer may open, truncate and close that path as it likes; the guarantees of the module
    docstring hold once it returns. Missing parent folders are created.
    """
    with _staged_file(path) as tmp:
        writer(tmp)


def atomic_write(path: PathLike, data: bytes | str, encoding: str = "utf-8") -> None:
    """Replace `path` with `data` (text is encoded with `encoding`) atomically and durably."""
    payload = data.encode(encoding) if isinstance(data, str) else data
    with _staged_file(path) as tmp:
        tmp.write_bytes(payload)


def atomic_write_json(path: PathLike, obj: Any, *, indent: int | None = 2) -> None:
    """Write `obj` as JSON (plus a final newline) atomically; NaN and infinities are written as
    JSON's common extension, as `json.dumps` does."""
    atomic_write(path, json.dumps(obj, indent=indent) + "\n")


# ---------------------------------------------------------------------------------- folders
def _fsync_tree(folder: Path) -> None:
    """fsync every file and folder under `folder` (the writer's library calls did not)."""
    for root, dirs, files in os.walk(folder, topdown=False):
        for name in files:
            path = os.path.join(root, name)
            if not os.path.islink(path):
                fsync_file(path)
        for name in dirs:
            if not os.path.islink(os.path.join(root, name)):
                fsync_folder(os.path.join(root, name))
    fsync_folder(folder)


def atomic_create_folder(path: PathLike, writer: Callable[[Path], object]) -> None:
    """Create the folder `path`, which must not exist, as one unit through `writer`, which
    fills the folder it is given (an empty temporary folder beside `path`).

    Once the writer returns, every file under the temporary folder is fsynced, it is renamed to
    `path` and the parent is fsynced. So `path` is absent or complete, whether the writer
    returns, raises or is killed; a killed writer's temporary is removed by
    `remove_stale_temporaries`, an exception's at once. A folder is written once and never
    replaced (immutable step folders, snapshots), which is why one rename suffices.

    Raises:
        FileExistsError: `path` exists (before the writer runs, or when it is done).
    """
    target = _resolve(path)
    if os.path.lexists(target):
        raise FileExistsError(f"{target} exists: a folder is created once, never replaced")
    make_folders(target.parent)
    tmp = _create_temp_folder(target)
    try:
        writer(tmp)
        _fsync_tree(tmp)
        if os.path.lexists(target):  # rename would replace an empty folder made meanwhile
            raise FileExistsError(f"{target} was created while it was being written")
        os.rename(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            _remove(tmp)
        raise
    fsync_folder(target.parent)
