"""MkDocs hooks: every public name of the API reference has a docstring.

mkdocstrings hides an object without a docstring and says nothing, so a
missing docstring would pass ``mkdocs build --strict`` unseen. Before the
build, this hook loads the packages with griffe (the loader mkdocstrings
uses, reading the sources without importing them) and logs a warning for
each public module, class, function, method, property or module attribute
of the modules in ``API_MODULES`` that has none; under ``--strict`` a
warning fails the build.
"""

from __future__ import annotations

import logging
from typing import Any

import griffe

API_MODULES = (
    "formation_env",
    "formation_env.batch",
    "formation_env.follower",
    "formation_env.config",
    "formation_env.actions",
    "formation_env.policy",
    "formation_env.evaluation.policies",
    "baselines",
    "agents",
    "formation_env.agents.kinds",
)
"""The modules of the API reference (``docs/api/``)."""

log = logging.getLogger("mkdocs.hooks.public_docstrings")


def undocumented(modules: tuple[str, ...] = API_MODULES) -> list[str]:
    """The paths of the public objects of ``modules`` that have no docstring."""
    loader = griffe.GriffeLoader(docstring_parser=griffe.Parser.google)
    for package in sorted({m.split(".")[0] for m in modules}):
        loader.load(package)
    loader.resolve_aliases(implicit=False, external=None)
    seen: set[str] = set()
    missing: list[str] = []

    def walk(obj: Any, in_class: bool) -> None:
        for name, member in obj.members.items():
            if name.startswith("_") or not member.is_public:
                continue
            target = member.final_target if member.is_alias else member
            if target.path in seen or target.is_module:
                continue
            seen.add(target.path)
            # Fields and instance attributes are documented by their class's
            # docstring (its Attributes section); properties are not.
            if in_class and target.is_attribute and "property" not in target.labels:
                continue
            if not target.docstring:
                missing.append(f"{obj.path}.{name} ({target.kind.value})")
            if target.is_class:
                walk(target, True)

    for path in modules:
        module = loader.modules_collection[path]
        if not module.docstring:
            missing.append(f"{path} (module)")
        walk(module, False)
    return missing


def on_pre_build(config: Any) -> None:
    """Warn about every public name of the API reference without a docstring."""
    for path in undocumented():
        log.warning("public name without a docstring: %s", path)
