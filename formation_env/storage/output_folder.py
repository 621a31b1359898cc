"""Output folders: where a command may write, one lock per folder, atomic staging.

The rule every ``formation`` command and trainer follows: it writes only
into a folder that is absent, empty, or marked (``MARKER``, a small JSON
file naming the command) as an earlier output of the same command; anything
else is refused with one line that says what to do (``OutputRefused``). An
``--out`` that is, holds or lies inside one of the command's inputs (an
agent, a scenario file, an optimum, a config) is refused, and so is the
working directory or a folder holding it.

Every command that writes a folder ``DIR`` holds the same lock,
``.DIR.lock`` beside it (the operating system's ``flock``, which ends with
the process however it ends), and removes the lock file when it is done, so
no lock file stays behind. The commands whose outputs are made whole
(``run``, ``evaluate``, ``compare``, ``optimum``, ``scenario show``) write
into a staging folder beside ``DIR`` and put it in place at the end with two
renames (``staged_output``): a late failure leaves ``DIR`` as it was, and a
run killed between the renames leaves the previous results in
``.DIR.old-*``, which the next start puts back. Their marker lists every
file they wrote, so a file someone added to the folder since is never
replaced with it. The trainers write in place (``claimed_output``).
"""

from __future__ import annotations

import contextlib
import glob
import json
import os
import secrets
import shutil
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from .files import _UMASK, _fsync_directory, atomic_write_text

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows: no advisory lock
    fcntl = None  # type: ignore[assignment]

MARKER = ".formation-output.json"
"""The file that marks a folder as a command's output: ``{"command": ...}``,
with ``"files"`` (every path it wrote) for the staged commands."""

ABSENT, EMPTY, OURS = "absent", "empty", "ours"
"""The states of a folder a command may write into."""

SIBLING_ROOM = 24
"""Characters the names beside ``DIR`` add to its own (``.DIR.staging-XXXXXXXX``)."""

Inputs = Iterable[tuple[str, "str | os.PathLike[str]"]]
"""A command's inputs: ``(what, path)`` pairs, e.g. ``("agent", "runs/ppo")``."""


class OutputRefused(ValueError):
    """A folder the command may not write into; the message says what to do."""


class DirectoryBusyError(OutputRefused):
    """Another process holds the folder's lock."""


def shown(path: str | os.PathLike[str]) -> str:
    """``path`` for a message: a long one is cut in the middle."""
    text = str(path)
    return text if len(text) <= 80 else f"{text[:40]}...{text[-30:]}"


def _overlap(a: Path, b: Path) -> bool:
    """Whether ``a`` and ``b`` are the same path or one holds the other."""
    return a == b or a in b.parents or b in a.parents


def _check_name(target: Path, label: str) -> None:
    """Refuse a folder name too long for the names written beside it."""
    ancestor = next((p for p in target.parents if p.exists()), target)
    try:
        limit = int(os.pathconf(ancestor, "PC_NAME_MAX"))
    except (OSError, ValueError, AttributeError):  # no pathconf (Windows)
        limit = 255
    length = len(os.fsencode(target.name))
    if length > limit - SIBLING_ROOM:
        raise OutputRefused(
            f"--out {label}: its name is {length} characters, at most "
            f"{limit - SIBLING_ROOM} here (the staging folder and the lock beside "
            "it add to it); give a shorter name"
        )


def output_target(out: str | os.PathLike[str], inputs: Inputs = ()) -> Path:
    """The folder ``out`` names, absolute, its symlinks resolved, checked.

    A symlink is written through: the folder it points to is the output.

    Raises:
        OutputRefused: ``out`` is a file, the working directory or holds it,
            overlaps an input, has too long a name, or cannot be reached.
    """
    label = shown(out)
    try:
        target = Path(out).resolve()
        _check_name(target, label)
        if target.exists() and not target.is_dir():
            raise OutputRefused(
                f"--out {label} is a file; give a folder (new, empty, or an "
                "earlier output of this command)"
            )
        nearest = next((p for p in target.parents if p.exists()), target)
        if not nearest.is_dir():
            raise OutputRefused(
                f"--out {label} is inside a file ({shown(nearest)}); give a folder"
            )
        here = Path.cwd().resolve()
        if target == here or target in here.parents:
            raise OutputRefused(
                f"--out {label} is the working directory or holds it; give a "
                "folder of its own, e.g. runs/NAME"
            )
        for what, path in inputs:
            if _overlap(target, Path(path).resolve()):
                raise OutputRefused(
                    f"--out {label} overlaps the {what} {shown(path)} (it is that "
                    "folder, inside it, or holds it); give an --out apart from the "
                    "inputs"
                )
    except (OSError, RuntimeError) as error:  # too long a path, a symlink loop
        why = error.strerror if isinstance(error, OSError) else error
        raise OutputRefused(f"cannot use --out {label}: {why or error}") from None
    return target


# ------------------------------------------------------------------ marker


def read_marker(folder: Path) -> dict[str, Any] | None:
    """The marker of ``folder`` (``{"command": ..., "files": ...}``), or None."""
    try:
        raw = json.loads((folder / MARKER).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    if not isinstance(raw, dict) or not isinstance(raw.get("command"), str):
        return None
    files = raw.get("files")
    if files is not None and not (
        isinstance(files, list) and all(isinstance(f, str) for f in files)
    ):
        return None
    return raw


def write_marker(
    folder: Path, command: str, files: Iterable[str] | None = None
) -> Path:
    """Mark ``folder`` as an output of ``command`` (listing ``files`` if given)."""
    record: dict[str, Any] = {"command": command}
    if files is not None:
        record["files"] = sorted(files)
    return atomic_write_text(folder / MARKER, json.dumps(record, indent=1) + "\n")


def _raise(error: OSError) -> None:
    raise error


def folder_entries(folder: Path) -> set[str]:
    """Every path under ``folder`` (files, folders, links), relative, POSIX."""
    found: set[str] = set()
    for root, dirs, files in os.walk(folder, onerror=_raise):  # links not followed
        base = Path(root).relative_to(folder)
        found.update((base / name).as_posix() for name in (*dirs, *files))
    return found


def _few(names: Iterable[str]) -> str:
    ordered = sorted(names)
    more = f", and {len(ordered) - 3} more" if len(ordered) > 3 else ""
    return ", ".join(ordered[:3]) + more


def output_state(folder: Path, command: str, label: str | None = None) -> str:
    """``ABSENT``, ``EMPTY`` or ``OURS``: whether ``command`` may write ``folder``.

    Raises:
        OutputRefused: ``folder`` holds files that are not an earlier output
            of ``command`` (the message says what to do).
    """
    label = label or shown(folder)
    if not folder.exists():
        return ABSENT
    marker = read_marker(folder)
    if marker is None:
        names = os.listdir(folder)  # the top level tells: no walk of a home folder
        if not names:
            return EMPTY
        raise OutputRefused(
            f"--out {label} holds files that {command} did not write "
            f"({_few(names)}); give a new or empty folder, or move them away"
        )
    if marker["command"] != command:
        raise OutputRefused(
            f"--out {label} is an output of {marker['command']}, not of {command}; "
            "give another --out"
        )
    listed = marker.get("files")
    extra = set()
    if listed is not None:
        extra = folder_entries(folder) - {MARKER} - set(listed)
    if extra:
        raise OutputRefused(
            f"--out {label} is an earlier output of {command} but also holds files "
            f"it did not write ({_few(extra)}); move them away or give another --out"
        )
    return OURS


def check_output(
    out: str | os.PathLike[str], command: str, inputs: Inputs = ()
) -> Path:
    """Refuse, before any work, an ``out`` that ``command`` may not write into.

    The checks of ``staged_output`` and ``claimed_output`` (which make them
    again for their length): the lock is taken and let go at once, so a
    folder another command holds, or a place where no lock can be made (a
    read-only disk), is refused now, not after the work.

    Returns:
        The folder, as ``output_target`` gives it.

    Raises:
        OutputRefused: as ``output_target`` and ``output_state``; another
            command holds the lock; the lock cannot be made.
    """
    target = output_target(out, inputs)
    label = shown(out)
    try:
        if not target.parent.is_dir():  # nothing there yet: no one holds it
            return target
        with folder_lock(target, command):
            output_state(target, command, label)
    except OSError as error:
        why = error.strerror or error
        raise OutputRefused(f"cannot write --out {label}: {why}") from None
    return target


# -------------------------------------------------------------------- lock


def lock_path(folder: Path) -> Path:
    """The lock of ``folder``: ``.NAME.lock`` beside it."""
    return folder.parent / f".{folder.name}.lock"


@contextlib.contextmanager
def folder_lock(folder: Path, command: str) -> Iterator[Path]:
    """Hold ``folder``'s lock for the block (one writer); the lock file goes after.

    The lock is the operating system's (``flock``), so a killed command
    leaves no stale lock; the file holds its holder's name for the message
    of a command refused meanwhile.

    Raises:
        DirectoryBusyError: another process holds the lock.
    """
    folder = Path(folder).resolve()
    path = lock_path(folder)
    fd = _acquire(path, folder, command)
    try:
        yield path
    finally:
        with contextlib.suppress(OSError):
            path.unlink()  # still held: a newcomer waiting on it retries
        os.close(fd)


def _acquire(path: Path, folder: Path, command: str) -> int:
    """Open and lock ``path``; retry when its holder removed it meanwhile."""
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666 & ~_UMASK)
        try:
            if fcntl is not None:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except OSError:
                    holder = os.read(fd, 200).decode(errors="replace").strip()
                    raise DirectoryBusyError(
                        f"--out {shown(folder)} is in use by another command "
                        f"({holder or 'unnamed'}); wait for it to end or give "
                        "another --out"
                    ) from None
            if _same_file(fd, path):
                os.ftruncate(fd, 0)
                os.write(fd, f"{command}, pid {os.getpid()}".encode())
                return fd
        except BaseException:
            os.close(fd)
            raise
        os.close(fd)


def _same_file(fd: int, path: Path) -> bool:
    """Whether ``path`` still names the open file ``fd``."""
    try:
        here, there = os.fstat(fd), os.stat(path)
    except FileNotFoundError:
        return False
    return (here.st_dev, here.st_ino) == (there.st_dev, there.st_ino)


# ---------------------------------------------------------------- recovery


def _siblings(target: Path, kind: str) -> list[Path]:
    """The ``.NAME.KIND-*`` folders beside ``target``, newest first."""
    pattern = f".{glob.escape(target.name)}.{kind}-*"
    found = [
        p for p in target.parent.glob(pattern) if p.is_dir() and not p.is_symlink()
    ]
    return sorted(found, key=lambda p: p.stat().st_mtime, reverse=True)


def recover(target: Path) -> None:
    """Put back what a killed command left beside ``target`` (its lock held).

    A command killed between its two renames left the previous results in
    ``.NAME.old-*`` and no ``target``: they are put back. One killed after
    them left the replaced results there: they go once ``target`` is marked
    by the command that marked them. Staging folders (a killed command's own
    partial outputs) go.
    """
    for stale in _siblings(target, "staging"):
        shutil.rmtree(stale, ignore_errors=True)
    olds = _siblings(target, "old")
    if olds and not target.exists():
        os.replace(olds.pop(0), target)
        _fsync_directory(target.parent)
    current = read_marker(target) if target.is_dir() else None
    for old in olds:
        earlier = read_marker(old)
        if current and earlier and earlier["command"] == current["command"]:
            shutil.rmtree(old, ignore_errors=True)


# -------------------------------------------------------------- the writers


@contextlib.contextmanager
def _parents_made(folder: Path) -> Iterator[None]:
    """Make ``folder``'s missing parents; those still empty at the end go."""
    missing = [p for p in folder.parents if not p.exists()]
    folder.parent.mkdir(parents=True, exist_ok=True)
    try:
        yield
    finally:
        for parent in missing:  # the nearest first
            try:
                parent.rmdir()
            except OSError:
                break


@contextlib.contextmanager
def staged_output(
    out: str | os.PathLike[str], command: str, inputs: Inputs = ()
) -> Iterator[Path]:
    """A fresh folder for ``command``'s outputs, put in place of ``out`` whole.

    The block writes into a staging folder beside ``out`` (so the renames
    are atomic); when it ends normally the staging folder is marked (listing
    its files) and replaces ``out``, an earlier output of ``command``; when
    it raises, ``out`` is left as it was and the staging folder goes. The
    lock is held for the block's length.

    Raises:
        OutputRefused: ``out`` may not be written (see the module), or
            another command holds its lock (``DirectoryBusyError``).
    """
    target = output_target(out, inputs)
    label = shown(out)
    with _parents_made(target), folder_lock(target, command):
        recover(target)
        output_state(target, command, label)
        stage = Path(
            tempfile.mkdtemp(prefix=f".{target.name}.staging-", dir=target.parent)
        )
        try:
            os.chmod(stage, 0o777 & ~_UMASK)
            yield stage
            write_marker(stage, command, folder_entries(stage))
            output_state(target, command, label)  # nothing added meanwhile
            _swap(stage, target)
        except BaseException:
            shutil.rmtree(stage, ignore_errors=True)
            raise


def _swap(stage: Path, target: Path) -> None:
    """Put ``stage`` in place of ``target`` (two renames), then remove the old."""
    old = None
    if target.exists():
        old = target.parent / f".{target.name}.old-{os.getpid()}-{secrets.token_hex(3)}"
        os.replace(target, old)
    try:
        os.replace(stage, target)
    except BaseException:
        if old is not None:
            os.replace(old, target)
        raise
    _fsync_directory(target.parent)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


@contextlib.contextmanager
def claimed_output(
    out: str | os.PathLike[str], command: str, inputs: Inputs = ()
) -> Iterator[str]:
    """Hold ``out``'s lock for the block and mark it as ``command``'s output.

    For the commands that write in place (the trainers). The block gets the
    folder's state before: ``ABSENT``, ``EMPTY`` or ``OURS`` (then it decides
    what an earlier run's files mean). When the block raises and the folder
    holds nothing but the marker written now, the marker goes (and the
    folder, if it was made now).

    Raises:
        OutputRefused: as ``staged_output``.
    """
    target = output_target(out, inputs)
    with _parents_made(target), folder_lock(target, command):
        recover(target)
        state = output_state(target, command, shown(out))
        target.mkdir(exist_ok=True)
        if state != OURS:
            write_marker(target, command)
        try:
            yield state
        except BaseException:
            if state != OURS and folder_entries(target) == {MARKER}:
                (target / MARKER).unlink()
                if state == ABSENT:
                    target.rmdir()
            raise
