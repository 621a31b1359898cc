"""The optional extras: what each feature needs, and how to install it.

A feature that needs an optional dependency checks for it before it starts
(``require``) and says which extra to install, in the form that matches how
this copy was installed (``install_hint``): ``pip install -e ".[X]"`` in
the clone for an editable install (or a source tree run in place), and
``pip install "formation-env[X]"`` for a wheel.
"""

from __future__ import annotations

import functools
import importlib.metadata
import importlib.util
import json
from pathlib import Path
from urllib.parse import unquote, urlparse

EXTRAS = {
    "render": "matplotlib (render_mode='human', the window)",
    "plots": "matplotlib, imageio, pillow, tqdm (figures, GIF animations, progress)",
    "video": "imageio-ffmpeg (MP4 animations)",
    "rl": "torch, stable-baselines3 (training and the shipped PPO agents)",
    "rllib": "ray[rllib] (the RLlib backend; pins gymnasium 1.2.x)",
    "torchrl": "torchrl, tensordict",
    "mpc": "casadi (NMPC and the episode optimum)",
    "onnx": "onnx, onnxruntime (formation export --onnx; ONNX policies without torch)",
}
"""Each extra of ``pyproject.toml`` and what it brings."""


DISTRIBUTION = "formation-env"
"""The project's name on PyPI (``pyproject.toml``)."""


def install_hint(extra: str) -> str:
    """The command that installs ``extra`` here, for a clone or for a wheel."""
    clone = source_tree()
    if clone is None:
        return f'pip install "{DISTRIBUTION}[{extra}]"'
    return f'pip install -e ".[{extra}]" (in {clone})'


@functools.cache
def source_tree() -> Path | None:
    """The clone this package runs from, or None for an install from a wheel.

    A clone is an editable install (pip's ``direct_url.json`` says
    ``dir_info.editable``) or, with no install recorded, a package folder
    next to the project's ``pyproject.toml`` (run in place, ``PYTHONPATH``).
    """
    here = Path(__file__).resolve().parent.parent
    try:
        record = importlib.metadata.distribution(DISTRIBUTION).read_text(
            "direct_url.json"
        )
    except importlib.metadata.PackageNotFoundError:
        return here if _is_project(here / "pyproject.toml") else None
    try:
        direct = json.loads(record or "{}")
    except ValueError:
        return None
    if not isinstance(direct, dict):
        return None
    dir_info = direct.get("dir_info")
    if not (isinstance(dir_info, dict) and dir_info.get("editable")):
        return None  # from an index or a wheel file
    url = urlparse(str(direct.get("url", "")))
    return Path(unquote(url.path)) if url.scheme == "file" else here


def _is_project(pyproject: Path) -> bool:
    """Whether ``pyproject`` is this project's (a source tree run in place)."""
    try:
        text = pyproject.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return False
    return f'name = "{DISTRIBUTION}"' in text


def missing(*modules: str) -> list[str]:
    """The top-level modules among ``modules`` that do not import here."""
    return [m for m in modules if not _findable(m)]


def _findable(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):  # a module blocked in sys.modules (None)
        return False


def require(extra: str, *modules: str, what: str) -> None:
    """Raise an ``ImportError`` naming the extra unless ``modules`` import.

    Args:
        extra: The extra that installs them (a key of ``EXTRAS``).
        modules: Top-level module names to look for (nothing is imported).
        what: The feature that needs them, for the message.
    """
    absent = missing(*modules)
    if absent:
        raise ImportError(
            f"{what} needs {', '.join(absent)} (the {extra} extra): "
            f"{install_hint(extra)}"
        )
