"""Atomic writes: a reader, or a restart after a crash, sees the old content or the new, never a mix.

Files (`atomic_write`, `atomic_write_json`, `atomic_open`, `atomic_write_with`): the content goes
to a temporary file in the target's folder, which is flushed and fsynced, renamed over the target
(`os.replace`: atomic on POSIX within one file system, hence the same folder) and then the folder
is fsynced. So:

- at every instant the target is either the complete old file (or absent) or the complete new
  one, whether the writer returns, raises, or is killed;
- once the call returns, the new content and its name survive a power cut (without the file's
  fsync the rename can reach the disk before the data, leaving an empty or torn file; without
  the folder's fsync the rename itself can be lost);
- on an exception the temporary file is removed and the target is untouched.

Folders (`atomic_write_folder`): several files that belong together (a checkpoint's weights,
config and optimizer state) are written into a temporary folder beside the target, fsynced, and
swapped in, so the folder is always the whole old version or the whole new one.

Temporaries are named ``.<target name>.<pid>.<8 hex digits>.tmp``; a folder moved aside during a
swap ends in ``.old`` instead. A writer that is killed leaves its temporary behind (nothing can
delete it), and `remove_stale_temporaries` deletes those whose process no longer exists.

Symbolic links are followed: the file or folder they point to is replaced, not the link.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import functools
import json
import os
import re
import secrets
import shutil
import stat
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any, Literal

PathLike = str | os.PathLike[str]

_TEMP_NAME = re.compile(r"\.(?P<name>.+)\.(?P<pid>[0-9]+)\.[0-9a-f]{8}\.(?P<kind>tmp|old)")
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
def _temp_path(target: Path, kind: Literal["tmp", "old"] = "tmp") -> Path:
    """A fresh name beside `target`; the pid lets a cleaner tell a dead writer's debris from a
    save in progress, the random part keeps concurrent writers (threads too) apart."""
    return target.with_name(f".{target.name}.{os.getpid()}.{secrets.token_hex(4)}.{kind}")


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

    Only names of this module's pattern (``.<name>.<pid>.<8 hex digits>.tmp`` or ``.old``) whose
    process no longer exists are touched: a save in progress (its process is alive) keeps its
    temporary, and nothing else in the folder is looked at. A folder that a swap had moved aside
    (``.old``) when its writer died before moving the new version in is renamed back to its
    name instead, so the target is the complete old version again.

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
    changed = False
    for entry in entries:
        match = _TEMP_NAME.fullmatch(entry.name)
        if match is None or _alive(int(match["pid"])):
            continue
        path, target = Path(entry.path), folder / match["name"]
        changed = True
        if match["kind"] == "old" and not os.path.lexists(target):
            with contextlib.suppress(FileNotFoundError):  # another cleaner got there first
                os.rename(path, target)
            continue
        _remove(path)
        removed.append(path)
    if changed:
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


@contextlib.contextmanager
def atomic_open(
    path: PathLike, mode: Literal["w", "wb"] = "wb", encoding: str = "utf-8"
) -> Iterator[IO[Any]]:
    """A file object whose content replaces `path` atomically when the ``with`` block ends
    without an exception (and is discarded when it raises)."""
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open writes whole files: mode 'w' or 'wb', not {mode!r}")
    with (
        _staged_file(path) as tmp,
        open(tmp, mode, encoding=encoding if mode == "w" else None) as fh,
    ):
        yield fh


def atomic_write(path: PathLike, data: bytes | str, encoding: str = "utf-8") -> None:
    """Replace `path` with `data` (text is encoded with `encoding`) atomically and durably."""
    payload = data.encode(encoding) if isinstance(data, str) else data
    with atomic_open(path, "wb") as fh:
        fh.write(payload)


def atomic_write_json(path: PathLike, obj: Any, *, indent: int | None = 2) -> None:
    """Write `obj` as JSON (plus a final newline) atomically; NaN and infinities are written as
    JSON's common extension, as `json.dumps` does."""
    atomic_write(path, json.dumps(obj, indent=indent) + "\n")


# ---------------------------------------------------------------------------------- folders
_AT_FDCWD = -100
_RENAME_EXCHANGE = 2


@functools.cache
def _renameat2() -> Any:
    """Linux's renameat2, or None where the C library lacks it."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


def _exchange(a: Path, b: Path) -> bool:
    """Swap two existing paths in one atomic step (renameat2 with RENAME_EXCHANGE).

    Returns False where the platform or the file system cannot, and the caller falls back to two
    renames.
    """
    fn = _renameat2()
    if fn is None:
        return False
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(a), None, str(b))


def _swap_in(tmp: Path, target: Path) -> None:
    """Put the folder `tmp` at `target`; the old version, if any, is removed afterwards."""
    parent = target.parent
    if not os.path.lexists(target):
        os.rename(tmp, target)
        fsync_folder(parent)
        return
    if _exchange(tmp, target):
        fsync_folder(parent)
        shutil.rmtree(tmp, ignore_errors=True)  # `tmp` now holds the old version
        return
    # Two renames: between them the target is absent and the old version waits under a `.old`
    # name, which `remove_stale_temporaries` renames back should the process die right there.
    aside = _temp_path(target, "old")
    os.rename(target, aside)
    try:
        os.rename(tmp, target)
    except BaseException:
        os.rename(aside, target)
        raise
    fsync_folder(parent)
    shutil.rmtree(aside, ignore_errors=True)


def _link_or_copy(src: str, dst: str) -> None:
    """A hard link (the same file: an open append handle keeps writing into the new version),
    or a copy where the file system has no hard links."""
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def _carry_over(old: Path, new: Path) -> None:
    """Bring the entries of `old` that `new` lacks into `new` (hard links, so no data is copied)."""
    if not old.is_dir():
        return
    for entry in os.scandir(old):
        dest = new / entry.name
        if os.path.lexists(dest):
            continue  # the writer's new version wins
        if entry.is_symlink():
            os.symlink(os.readlink(entry.path), dest)
        elif entry.is_dir():
            shutil.copytree(entry.path, dest, symlinks=True, copy_function=_link_or_copy)
        else:
            _link_or_copy(entry.path, str(dest))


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


def _working_folder() -> str | None:
    try:
        return os.getcwd()
    except FileNotFoundError:
        return None


def atomic_write_folder(
    path: PathLike, writer: Callable[[Path], object], *, keep_other_entries: bool = False
) -> None:
    """Write the folder `path` as one unit through `writer`, which fills the folder it is given
    (an empty temporary folder beside `path`).

    Once the writer returns, every file under the new folder is fsynced and the new folder
    replaces the old one: in one atomic exchange where the system has one (Linux renameat2),
    otherwise by two renames (old moved aside, new moved in) whose crash window
    `remove_stale_temporaries` on the parent repairs. Either way the folder is the whole old
    version or the whole new one, never a mix, and the parent is fsynced before the call
    returns. On an exception the temporary folder is removed and `path` is untouched.

    Args:
        path: the folder to replace (created when absent, with its missing parents).
        writer: fills the folder it is given.
        keep_other_entries: carry over, as hard links, the entries of the old folder that the
            writer did not write (a run folder's log next to its checkpoint). Entries created in
            the old folder while the writer runs are lost, so the folder must have no other
            writer.

    A reader that opens the folder's files one by one across a swap can still pair files of two
    versions; one that must not opens the folder once (``os.open``) and its files relative to it.
    """
    target = _resolve(path)
    if os.path.lexists(target) and not target.is_dir():
        raise NotADirectoryError(f"{target} exists and is not a folder")
    make_folders(target.parent)
    tmp = _create_temp_folder(target)
    cwd = _working_folder()
    try:
        writer(tmp)
        if keep_other_entries:
            _carry_over(target, tmp)
        _keep_mode(target, tmp)
        _fsync_tree(tmp)
        _swap_in(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            _remove(tmp)
        raise
    if cwd is not None and Path(cwd).is_relative_to(target):
        # the process's working folder was the old version, now deleted: re-enter it by name
        with contextlib.suppress(OSError):
            os.chdir(cwd)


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
