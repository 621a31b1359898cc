"""Atomic file writes: a temporary file in the same directory, then a rename.

Every file the project writes (episode logs, metrics, timings, comparison
tables, figures, policy files, checkpoints) goes through these helpers, so
that a crash, a full disk or a bad value half-way through a write never
leaves a half-written file, and never destroys the previous version: the
target is replaced (``os.replace``, atomic on POSIX and Windows) only once
the new content is complete and flushed to the disk (``fsync`` of the file,
then of its directory after the rename). Where a command may write a folder,
and its lock, are ``formation_env.storage.output_folder``'s.
"""

from __future__ import annotations

import contextlib
import os
import re
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO, Any

_UMASK = os.umask(0)
os.umask(_UMASK)  # read once: files get the usual 0o666 & ~umask, not mkstemp's 0o600


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """A temporary path to write ``path``'s new content to; renamed on success.

    The temporary file is in the same directory (so the rename is atomic) and
    ends with the target's suffix (so tools that infer a format from it, such
    as ``savefig`` or stable-baselines3's ``save``, still do). If the block
    raises, the temporary file is removed and ``path`` is left as it was.

    Example::

        with atomic_path("model.zip") as tmp:
            model.save(tmp)
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    handle, name = tempfile.mkstemp(
        prefix=f".{target.name}.", suffix=f".tmp{target.suffix}", dir=target.parent
    )
    os.close(handle)
    tmp = Path(name)
    os.chmod(tmp, 0o666 & ~_UMASK)
    try:
        yield tmp
        _fsync_file(tmp)
        os.chmod(tmp, 0o666 & ~_UMASK)  # a writer may have made the file anew
        os.replace(tmp, target)
        _fsync_directory(target.parent)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _fsync_file(path: Path) -> None:
    """Flush ``path``'s content to the disk (before it is renamed into place)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_directory(directory: Path) -> None:
    """Flush a directory's entries (a rename in it), where the OS allows it."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # Windows cannot open a directory
        return
    try:
        os.fsync(fd)
    except OSError:  # some file systems refuse fsync on a directory
        pass
    finally:
        os.close(fd)


def remove_stale_temporaries(directory: str | os.PathLike[str]) -> list[Path]:
    """Remove the temporary files a killed write left in ``directory``.

    They are the ``.NAME.XXXXXXXX.tmpSUFFIX`` files of ``atomic_path``; call
    this only where no other writer is at work (a run holding its lock).

    Returns:
        The files removed.
    """
    removed: list[Path] = []
    folder = Path(directory)
    if not folder.is_dir():
        return removed
    for path in folder.glob(".*.tmp*"):
        if path.is_file() and ".tmp" in path.name:
            path.unlink(missing_ok=True)
            removed.append(path)
    return removed


@contextlib.contextmanager
def atomic_open(
    path: str | os.PathLike[str], mode: str = "w", **kwargs: Any
) -> Iterator[IO[Any]]:
    """``open`` for writing, atomically: the file appears complete or not at all.

    Args:
        path: The target file.
        mode: ``"w"`` (text) or ``"wb"`` (bytes).
        **kwargs: Passed to ``open`` (``newline``, ``encoding``, ...).
    """
    if mode not in ("w", "wb"):
        raise ValueError(
            f"atomic_open writes whole files: mode 'w' or 'wb', not {mode!r}"
        )
    with atomic_path(path) as tmp:
        with open(tmp, mode, **kwargs) as file:
            yield file
            file.flush()
            os.fsync(file.fileno())


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` to ``path`` atomically; returns ``path``."""
    with atomic_open(path, "w", encoding="utf-8") as file:
        file.write(text)
    return Path(path)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns ``path``."""
    with atomic_open(path, "wb") as file:
        file.write(data)
    return Path(path)


UNSAFE = re.compile(r"[^A-Za-z0-9_-]+")
MAX_NAME = 60


def safe_name(text: str) -> str:
    """A file-name part for ``text``: letters, digits, ``_`` and ``-`` only.

    Every other run of characters (``/``, ``.``, ``:``, spaces) becomes one
    ``-``, so that the name cannot leave its directory, hide a suffix or be
    empty: ``"../x.py:policy"`` gives ``"x-py-policy"``.
    """
    name = UNSAFE.sub("-", str(text)).strip("-")[:MAX_NAME].strip("-")
    return name or "unnamed"


def distinct_names(items: Iterable[str]) -> dict[str, str]:
    """``safe_name`` of each item, made distinct (``-2``, ``-3``, ... on a clash)."""
    names: dict[str, str] = {}
    used: set[str] = set()
    for item in dict.fromkeys(items):
        base = name = safe_name(item)
        count = 1
        while name in used:
            count += 1
            name = f"{base}-{count}"
        used.add(name)
        names[item] = name
    return names
