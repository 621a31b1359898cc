"""The peers: MPE2 ``simple_spread`` and VMAS, loaded or said why not.

Both come from the ``bench`` extra; a peer
that does not import is ``NotMeasured`` with the reason, never a stored
figure.
"""

from __future__ import annotations

import importlib
import re
from importlib import metadata
from typing import Any

from formation_env.extras import install_hint

from .measuring import NotMeasured, reason_of


def version_of(distribution: str, module: Any = None) -> str:
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return str(getattr(module, "__version__", "?"))


SPREAD_NAME = re.compile(r"^simple_spread_v(\d+)$")


def load_mpe2() -> tuple[Any, str]:
    """The newest ``mpe2.simple_spread_vN`` that imports, and what it is.

    Raises:
        NotMeasured: mpe2 does not import, or none of its ``simple_spread_vN``.
    """
    try:
        mpe2 = importlib.import_module("mpe2")
    except Exception as error:
        raise NotMeasured(
            f"mpe2 does not import ({reason_of(error)}); "
            f"install the bench extra: {install_hint('bench')}"
        ) from error
    version = version_of("mpe2", mpe2)
    names = {str(name) for name in dir(mpe2)}
    try:
        import pkgutil

        names.update(info.name for info in pkgutil.iter_modules(mpe2.__path__))
    except Exception:  # a namespace or a stand-in without __path__
        pass
    found = sorted(
        (int(match.group(1)) for name in names if (match := SPREAD_NAME.match(name))),
        reverse=True,
    )
    if not found:
        raise NotMeasured(f"mpe2 {version} has no simple_spread_vN module")
    failed: list[str] = []
    for n in found:
        try:
            module = importlib.import_module(f"mpe2.simple_spread_v{n}")
        except Exception as error:
            failed.append(f"simple_spread_v{n}: {reason_of(error)}")
            continue
        newest = "the newest" if not failed else "; newer failed: " + "; ".join(failed)
        return module, f"mpe2 {version}, simple_spread_v{n} ({newest})"
    raise NotMeasured(
        f"no simple_spread_vN of mpe2 {version} imports: " + "; ".join(failed)
    )


def load_vmas() -> tuple[Any, Any, str]:
    """``(torch, vmas, what it is)``.

    Raises:
        NotMeasured: torch or vmas does not import.
    """
    try:
        torch = importlib.import_module("torch")
        vmas = importlib.import_module("vmas")
    except Exception as error:
        raise NotMeasured(
            f"vmas does not import ({reason_of(error)}); "
            f"install the bench extra: {install_hint('bench')}"
        ) from error
    return (
        torch,
        vmas,
        f"vmas {version_of('vmas', vmas)}, torch {version_of('torch', torch)}",
    )
