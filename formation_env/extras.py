"""The optional extras: what each feature needs, and how to install it.

A feature that needs an optional dependency checks for it before it starts
(``require``) and says which extra to install, in the form that works from
a clone of the repository (the package is installed from source, not from
an index).
"""

from __future__ import annotations

import importlib.util

EXTRAS = {
    "render": "matplotlib (render_mode='rgb_array' / 'human')",
    "plots": "matplotlib, imageio, pillow, tqdm (figures, GIF animations, progress)",
    "video": "imageio-ffmpeg (MP4 animations)",
    "rl": "torch, stable-baselines3 (training and the shipped PPO agents)",
    "rllib": "ray[rllib] (the RLlib backend; pins gymnasium 1.2.x)",
    "torchrl": "torchrl, tensordict",
    "mpc": "casadi (NMPC and the episode optimum)",
    "stats": "rliable (formation compare --runs: statistics over training runs)",
    "onnx": "onnx, onnxruntime (formation export --onnx; ONNX policies without torch)",
}
"""Each extra of ``pyproject.toml`` and what it brings."""


def install_hint(extra: str) -> str:
    """The command that installs ``extra`` from a clone of the repository."""
    return f'pip install -e ".[{extra}]" (from a clone of formation_env)'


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
