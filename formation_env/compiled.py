"""The ``njit`` of numba with an on-disk cache keyed on every source it compiles from.

numba's own cache (``cache=True``) keys a compiled function on its module
file (its stamp: the bytes, or the time and size in older numba) and its
own bytecode. A compiled caller embeds the code
of the compiled functions it calls, so editing a callee in another module
(``geometry.ssoc_point_row`` under ``sim.kernels.step``) left the caller's
cached machine code in force, and the old formula ran. ``compiled`` adds
to that stamp a digest of the bytes of the function's module and of every
module of this package that it imports, directly or through another
(``source_closure``): the modules its compiled callees and the constants it
reads come from. An edit to any of them misses the cache, the function is
compiled again and that result is cached under the new key; a tree left as
it was loads as before, in milliseconds.
"""

from __future__ import annotations

import ast
import functools
import hashlib
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from numba import njit
from numba.core.caching import (
    CompileResultCacheImpl,
    FunctionCache,
    InTreeCacheLocator,
    IPythonCacheLocator,
    UserProvidedCacheLocator,
    UserWideCacheLocator,
    ZipCacheLocator,
)
from numba.core.dispatcher import Dispatcher

PACKAGE = __name__.partition(".")[0]
"""The package whose modules count (``formation_env``)."""
PACKAGE_ROOT = Path(__file__).resolve().parent
"""Its folder: module ``formation_env.a.b`` is ``a/b.py`` (or ``a/b/__init__.py``)."""

F = TypeVar("F", bound=Callable[..., Any])


def module_path(name: str) -> Path | None:
    """The source file of module ``name`` of this package, or None (another package)."""
    parts = name.split(".")
    if parts[0] != PACKAGE:
        return None
    base = PACKAGE_ROOT.joinpath(*parts[1:])
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path
    return None


def _imported_modules(name: str, path: Path) -> set[str]:
    """The modules that module ``name`` (source ``path``) imports at its top level."""
    tree = ast.parse(path.read_bytes(), filename=str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in tree.body:
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                head = ".".join(base + ([node.module] if node.module else []))
            else:
                head = node.module or ""
            found.add(head)
            # ``from package import module`` names a module too
            found.update(f"{head}.{alias.name}" for alias in node.names)
    return found


@functools.cache
def source_closure(name: str) -> tuple[Path, ...]:
    """The files of module ``name`` and of every module of this package it imports.

    Followed through the imports at the top of each module (where compiled
    callees and compile-time constants come from), sorted.
    """
    seen: dict[str, Path] = {}
    pending = [name]
    while pending:
        current = pending.pop()
        if current in seen:
            continue
        path = module_path(current)
        if path is None:
            continue
        seen[current] = path
        pending.extend(_imported_modules(current, path) - set(seen))
    return tuple(sorted(set(seen.values())))


@functools.cache
def source_digest(name: str) -> str:
    """sha256 over the (relative) paths and the bytes of ``source_closure(name)``."""
    digest = hashlib.sha256()
    for path in source_closure(name):
        digest.update(str(path.relative_to(PACKAGE_ROOT.parent)).encode())
        digest.update(b"\0")
        digest.update(path.read_bytes())
        digest.update(b"\0")
    return digest.hexdigest()


def _stamped(locator: Any) -> Any:
    """The cache locator class ``locator``, its source stamp with ``source_digest``."""

    class Stamped(locator):
        module_name = ""

        @classmethod
        def from_function(cls, py_func: Callable[..., Any], py_file: str) -> Any:
            found = super().from_function(py_func, py_file)
            if found is not None:
                found.module_name = py_func.__module__
            return found

        def get_source_stamp(self) -> Any:
            return (super().get_source_stamp(), source_digest(self.module_name))

    Stamped.__name__ = Stamped.__qualname__ = f"Sources{locator.__name__}"
    return Stamped


class SourcesCacheImpl(CompileResultCacheImpl):
    """numba's cache of compile results, its locators ``_stamped``.

    A stamp that differs from the index's (the function's file or any of
    ``source_closure`` changed) makes numba drop the index: the function is
    compiled again, and the new result is cached under the new stamp.
    """

    _locator_classes = [
        _stamped(locator)
        for locator in (
            UserProvidedCacheLocator,
            InTreeCacheLocator,
            UserWideCacheLocator,
            IPythonCacheLocator,
            ZipCacheLocator,
        )
    ]


class SourcesCache(FunctionCache):
    """numba's per-function cache with the locators of ``SourcesCacheImpl``."""

    _impl_class = SourcesCacheImpl


def compiled(function: F | None = None, **options: Any) -> Any:
    """``numba.njit(**options)`` cached on disk under ``SourcesCache``.

    Used as ``@compiled`` or ``@compiled(inline="always")``; ``cache`` is
    not an option (the cache is always on).
    """
    if "cache" in options:
        raise TypeError("compiled() always caches; do not pass cache=")

    def decorate(func: F) -> Any:
        dispatcher = njit(**options)(func)
        if isinstance(dispatcher, Dispatcher):  # not under NUMBA_DISABLE_JIT
            # what dispatcher.enable_caching() sets, with our cache class
            dispatcher._cache = SourcesCache(func)  # type: ignore[attr-defined]
        return dispatcher

    return decorate if function is None else decorate(function)
