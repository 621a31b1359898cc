"""Atomic file writes: a temporary file in the same directory, then a rename.

Every file the project writes (episode logs, metrics, timings, comparison
tables, figures, policy files, checkpoints) goes through these helpers, so
that a crash, a full disk or a bad value half-way through a write never
leaves a half-written file, and never destroys the previous version: the
target is replaced (``os.replace``, atomic on POSIX and Windows) only once
the new content is complete and flushed.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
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
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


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
