"""Reading the files a user gives: regular files, bounded, plain data only.

Every YAML or JSON file the project reads from outside (scenario files,
hyperparameter recipes, an agent's ``policy.json``, a run's ``latest.json``
and ``run.json``) is read here, by ``load_yaml`` / ``load_json`` (or
``read_text`` and ``parse_yaml`` / ``parse_json``), with these rules:

- only a regular file is read: a FIFO, a device (``/dev/zero``), a directory
  or a link to one of them is refused before a byte is read, so a read
  never blocks;
- at most ``MAX_TEXT_BYTES`` (1 MiB) are read, unless the caller sets
  another limit (``check_regular_file`` does the same for the binary files
  other libraries read: safetensors, ONNX);
- YAML follows ``yaml.safe_load``'s rules (no tags that build objects, no
  code) and has no aliases or anchors (``*a``, ``&a``: 500 bytes of aliases
  expand to gigabytes), mapping keys are strings, none given twice;
- JSON has no key given twice;
- nesting is at most ``MAX_DEPTH`` deep and an integer at most
  ``MAX_INTEGER`` (``2**63 - 1``) in magnitude, so no later check overflows
  a float or recurses without end (``check_plain`` holds any parsed value,
  e.g. a ``--option`` literal, to the same bounds).

A refusal is an ``InputFileError`` (a ``ValueError``) of one line naming the
file (and the line, for YAML); ``shorten`` keeps any value an error quotes
short.
"""

from __future__ import annotations

import functools
import json
import os
import reprlib
import stat
import zipfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

MAX_TEXT_BYTES = 1 << 20
"""The largest YAML or JSON file read, bytes (1 MiB)."""

MAX_DEPTH = 32
"""The deepest nesting of lists and mappings in a file (or a ``--option``)."""

MAX_INTEGER = 2**63 - 1
"""The largest magnitude of an integer in a file (or a ``--option``)."""

MAX_QUOTE = 80
"""The most characters of a value an error message quotes."""

_MAX_DIGITS = len(str(MAX_INTEGER))


class InputFileError(ValueError):
    """A file refused: not a regular file, too large, or not plain data."""


class _Quoter(reprlib.Repr):
    """``reprlib``'s short repr, which never writes out a huge integer."""

    def __init__(self) -> None:
        super().__init__()
        self.maxlevel = 3
        self.maxstring = MAX_QUOTE
        self.maxother = MAX_QUOTE

    def repr_int(self, x: int, level: int) -> str:
        """The integer, or its size if it is huge (no slow conversion)."""
        if x.bit_length() > 128:
            return f"<an integer of {x.bit_length()} bits>"
        return super().repr_int(x, level)


_QUOTER = _Quoter()


def shorten(value: Any, limit: int = MAX_QUOTE) -> str:
    """``repr(value)`` cut to ``limit`` characters (nested values summarized).

    Safe on any value: a deep or self-referencing one, a huge integer, a
    long string or list is summarized, never written out whole.
    """
    try:
        text = _QUOTER.repr(value)
    except Exception:  # a repr that raises: say what it is
        text = f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _kind(mode: int) -> str:
    """What a non-regular file is, for the error."""
    kinds = (
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISDIR, "a directory"),
        (stat.S_ISSOCK, "a socket"),
    )
    return next((name for test, name in kinds if test(mode)), "not a regular file")


def _refuse_size(path: Path, what: str, size: int, limit: int) -> InputFileError:
    return InputFileError(
        f"{what} {path} is larger than {limit:,} bytes (it has {size:,} or more): "
        "refused"
    )


def _open_regular(path: Path, what: str) -> int:
    """A descriptor open for reading on ``path``, which must be a regular file.

    The file is opened without blocking (a FIFO with no writer would block
    ``open``) and its type checked on the open descriptor, so that what is
    read is what was checked.
    """
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except OSError as error:
        raise InputFileError(
            f"cannot read the {what} {path}: {error.strerror}"
        ) from None
    mode = os.fstat(fd).st_mode
    if not stat.S_ISREG(mode):
        os.close(fd)
        raise InputFileError(
            f"the {what} {path} is {_kind(mode)}, not a regular file: only "
            "regular files are read"
        )
    return fd


def check_regular_file(path: str | os.PathLike[str], what: str, limit: int) -> Path:
    """``path`` if it is a regular file of at most ``limit`` bytes (links followed).

    For the binary files other libraries open by name (safetensors, ONNX).

    Raises:
        InputFileError: naming the file and what it is.
    """
    file = Path(path)
    fd = _open_regular(file, what)
    try:
        size = os.fstat(fd).st_size
    finally:
        os.close(fd)
    if size > limit:
        raise _refuse_size(file, f"the {what}", size, limit)
    return file


def read_bytes(
    path: str | os.PathLike[str], what: str, limit: int = MAX_TEXT_BYTES
) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes.

    Raises:
        InputFileError: the file cannot be read, is not a regular file or is
            larger than ``limit``.
    """
    file = Path(path)
    fd = _open_regular(file, what)
    with os.fdopen(fd, "rb") as stream:
        data = stream.read(limit + 1)
    if len(data) > limit:
        raise _refuse_size(file, f"the {what}", len(data), limit)
    return data


def read_text(
    path: str | os.PathLike[str], what: str, limit: int = MAX_TEXT_BYTES
) -> str:
    """The UTF-8 text of a regular file of at most ``limit`` bytes.

    Raises:
        InputFileError: as ``read_bytes``, or the file is not UTF-8.
    """
    data = read_bytes(path, what, limit)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise InputFileError(
            f"the {what} {path} is not UTF-8 text (byte {error.start})"
        ) from None


# ----------------------------------------------------------------- the checks


def _integer_error(value: int | str) -> str:
    size = (
        f"{len(value.lstrip('+-'))} digits"
        if isinstance(value, str)
        else shorten(value)
    )
    return (
        f"integers must be at most {MAX_INTEGER} in magnitude (2**63 - 1), got {size}"
    )


def check_plain(value: Any, where: str) -> None:
    """Refuse nesting deeper than ``MAX_DEPTH`` and integers beyond ``MAX_INTEGER``.

    Walks lists, tuples, sets and mappings (keys and values) without
    recursion.

    Raises:
        InputFileError: ``"{where}: ..."``.
    """
    stack: list[tuple[Any, int]] = [(value, 0)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, bool):
            continue
        if isinstance(item, int):
            if abs(item) > MAX_INTEGER:
                raise InputFileError(f"{where}: {_integer_error(item)}")
            continue
        children: Iterable[Any]
        if isinstance(item, dict):
            children = [*item.keys(), *item.values()]
        elif isinstance(item, (list, tuple, set, frozenset)):
            children = item
        else:
            continue
        if depth >= MAX_DEPTH:
            raise InputFileError(
                f"{where}: lists and mappings nested more than {MAX_DEPTH} deep"
            )
        stack.extend((child, depth + 1) for child in children)


# ----------------------------------------------------------------------- YAML


def _yaml() -> Any:
    """The ``yaml`` module (pyyaml, a core dependency)."""
    import yaml

    return yaml


class _Refusal(Exception):
    """What the strict loader refuses, with the YAML mark (line) it is at."""

    def __init__(self, problem: str, mark: Any) -> None:
        super().__init__(problem)
        self.problem, self.mark = problem, mark


@functools.cache
def strict_loader() -> type:
    """The strict YAML loader class (made once; subclass it to keep lines).

    ``StrictLoader``: ``yaml.SafeLoader`` with the rules of this module.
    """
    yaml = _yaml()

    class StrictLoader(yaml.SafeLoader):  # type: ignore[name-defined]
        """``yaml.SafeLoader`` with the rules of ``formation_env.storage.reading``.

        No aliases or anchors, deep nesting, keys other than strings, a key
        given twice or a huge integer.

        Subclasses may override ``finish_mapping`` and ``finish_sequence``
        (e.g. to keep the line of each entry).
        """

        def __init__(self, stream: str) -> None:
            super().__init__(stream)
            self.depth = 0

        def compose_node(self, parent: Any, index: Any) -> Any:
            event = self.peek_event()
            if isinstance(event, yaml.AliasEvent):
                raise _Refusal(
                    f"aliases (*{event.anchor}) are not allowed: write the value out",
                    event.start_mark,
                )
            if event.anchor is not None:
                raise _Refusal(
                    f"anchors (&{event.anchor}) are not allowed: write the value "
                    "out where it is used",
                    event.start_mark,
                )
            self.depth += 1
            try:
                if self.depth > MAX_DEPTH:
                    raise _Refusal(
                        f"lists and mappings nested more than {MAX_DEPTH} deep",
                        event.start_mark,
                    )
                return super().compose_node(parent, index)
            finally:
                self.depth -= 1

        def construct_mapping(self, node: Any, deep: bool = False) -> Any:
            if not isinstance(node, yaml.MappingNode):
                raise _Refusal("expected a mapping", node.start_mark)
            self.flatten_mapping(node)
            out: dict[str, Any] = {}
            lines: dict[str, int] = {}
            for key_node, value_node in node.value:
                key = self.construct_object(key_node, deep=True)
                line = key_node.start_mark.line + 1
                if not isinstance(key, str):
                    raise _Refusal(
                        f"keys must be strings, got {shorten(key)}", key_node.start_mark
                    )
                if key in out:
                    raise _Refusal(
                        f"duplicate key {shorten(key)} (first on line {lines[key]})",
                        key_node.start_mark,
                    )
                out[key] = self.construct_object(value_node, deep=True)
                lines[key] = line
            return self.finish_mapping(node, out, lines)

        def finish_mapping(
            self, node: Any, mapping: dict[str, Any], lines: dict[str, int]
        ) -> Any:
            """The mapping of ``node`` (its keys' lines, 1-based, in ``lines``)."""
            return mapping

        def construct_list(self, node: Any) -> Any:
            """A sequence node's items."""
            items = [self.construct_object(item, deep=True) for item in node.value]
            return self.finish_sequence(node, items)

        def finish_sequence(self, node: Any, items: list[Any]) -> Any:
            """The list built of ``node``."""
            return items

        def construct_bounded_int(self, node: Any) -> int:
            """An integer of at most ``MAX_INTEGER`` in magnitude."""
            text = str(self.construct_scalar(node)).replace("_", "")
            if len(text.lstrip("+-")) > _MAX_DIGITS + 2:  # before a slow int()
                raise _Refusal(_integer_error(text), node.start_mark)
            value: int = super().construct_yaml_int(node)
            if abs(value) > MAX_INTEGER:
                raise _Refusal(_integer_error(value), node.start_mark)
            return value

    tags = "tag:yaml.org,2002:"
    StrictLoader.add_constructor(f"{tags}map", StrictLoader.construct_mapping)
    StrictLoader.add_constructor(f"{tags}seq", StrictLoader.construct_list)
    StrictLoader.add_constructor(f"{tags}int", StrictLoader.construct_bounded_int)
    return StrictLoader


def parse_yaml(text: str, name: str, loader: type | None = None) -> Any:
    """The data of YAML ``text`` by the rules of this module.

    Args:
        text: The YAML.
        name: The file's name, for errors.
        loader: A subclass of ``strict_loader()`` (default: that loader).

    Raises:
        InputFileError: ``"{name}, line N: ..."``.
    """
    yaml = _yaml()
    stream = (loader or strict_loader())(text)
    try:
        return stream.get_single_data()
    except _Refusal as refusal:
        raise InputFileError(
            f"{name}, line {refusal.mark.line + 1}: {refusal}"
        ) from None
    except yaml.MarkedYAMLError as error:
        mark = error.problem_mark or error.context_mark
        line = f", line {mark.line + 1}" if mark is not None else ""
        raise InputFileError(f"{name}{line}: not valid YAML: {error.problem}") from None
    except yaml.YAMLError as error:
        raise InputFileError(f"{name}: not valid YAML: {error}") from None
    except RecursionError:
        raise InputFileError(
            f"{name}: lists and mappings nested more than {MAX_DEPTH} deep"
        ) from None
    finally:
        stream.dispose()


def load_yaml(path: str | os.PathLike[str], what: str) -> Any:
    """``parse_yaml`` of a file read by ``read_text`` (``what`` names it)."""
    return parse_yaml(read_text(path, what), str(path))


# ----------------------------------------------------------------------- JSON


def _unique_pairs(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _Refusal(f"duplicate key {shorten(key)}", None)
        out[key] = value
    return out


def _bounded_int(text: str) -> int:
    if len(text.lstrip("-")) > _MAX_DIGITS or abs(int(text)) > MAX_INTEGER:
        raise _Refusal(_integer_error(text), None)
    return int(text)


def parse_json(text: str, name: str) -> Any:
    """The data of JSON ``text``: no key twice, ``MAX_DEPTH``, ``MAX_INTEGER``.

    Raises:
        InputFileError: ``"{name}: ..."``.
    """
    try:
        data = json.loads(text, object_pairs_hook=_unique_pairs, parse_int=_bounded_int)
    except _Refusal as refusal:
        raise InputFileError(f"{name}: {refusal}") from None
    except json.JSONDecodeError as error:
        raise InputFileError(
            f"{name}, line {error.lineno}: not valid JSON: {error.msg}"
        ) from None
    except RecursionError:
        raise InputFileError(
            f"{name}: lists and mappings nested more than {MAX_DEPTH} deep"
        ) from None
    check_plain(data, name)
    return data


def load_json(path: str | os.PathLike[str], what: str) -> Any:
    """``parse_json`` of a file read by ``read_text`` (``what`` names it)."""
    return parse_json(read_text(path, what), str(path))


# ------------------------------------------------------------------------ zip


def check_zip_sizes(
    archive: zipfile.ZipFile, name: str, limit: int, members: int = 64
) -> None:
    """Refuse an archive whose directory declares too much to extract.

    The uncompressed sizes of the zip directory are summed before anything
    is extracted (``zipfile`` never reads a member past its declared size).

    Args:
        archive: The open archive.
        name: Its file, for errors.
        limit: The most bytes all members may hold uncompressed.
        members: The most members it may have.

    Raises:
        InputFileError: naming the file and the limit.
    """
    entries = archive.infolist()
    if len(entries) > members:
        raise InputFileError(
            f"{name} has {len(entries):,} members, more than {members}: refused"
        )
    total = sum(info.file_size for info in entries)
    if total > limit:
        raise InputFileError(
            f"{name} would extract to {total:,} bytes, more than {limit:,}: refused"
        )
