"""The optional extras: what each feature needs, and how to install it.

A feature that needs an optional dependency checks for it before it starts
(``require``) and says which extra to install, in the form that matches how
this copy was installed (``install_hint``): ``pip install -e ".[X]"`` in
the clone for an editable install (or a source tree run in place), and
``pip install "formation-env[X]"`` for a wheel.
"""

from __future__ import annotations

import functools
import importlib.util
from pathlib import Path

EXTRAS = {
    "render": "matplotlib (render_mode='human', the window)",
    "plots": "matplotlib, imageio, pillow, tqdm (figures, GIF animations, progress)",
    "video": "imageio-ffmpeg (MP4 animations)",
    "rl": "torch, stable-baselines3 (training and the shipped PPO agents)",
    "rllib": "ray[rllib] (the RLlib backend; pins gymnasium 1.2.x)",
    "torchrl": "torchrl, tensordict",
    "mpc": "casadi (NMPC and the episode optimum)",
    "stats": "rliable (formation compare --runs: statistics over training runs)",
    "onnx": "onnx, onnxruntime (formation export --onnx; ONNX policies without torch)",
    "dataset": "minari, h5py, pillow (formation dataset, Minari datasets)",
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


PACKAGE_DIR = Path(__file__).resolve().parent
"""The folder of the ``formation_env`` package that runs."""


@functools.cache
def source_tree(package: Path = PACKAGE_DIR) -> Path | None:
    """The clone this package runs from, or None for an install from a wheel.

    The package runs from a clone when the folder above it holds the
    project's ``pyproject.toml``: an editable install (pip's ``-e``) or a
    source tree run in place; a wheel's copy sits in ``site-packages``.
    """
    pyproject = package.parent / "pyproject.toml"
    try:
        text = pyproject.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return None
    return package.parent if f'name = "{DISTRIBUTION}"' in text else None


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
