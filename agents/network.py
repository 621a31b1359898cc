"""A trained actor's weights in a file that cannot carry code (``policy.safetensors``).

Inference needs only the actor network of a PPO agent: the MLP
``obs (5,) -> tanh -> ... -> tanh -> mean action (2,)`` that
stable-baselines3's ``MlpPolicy`` evaluates deterministically, then clipped
to the action space ``[-1, 1]``. Its weights are stored with safetensors (raw
tensors and a JSON header: nothing in it is executed on load), the layer
widths and the activation in the header's metadata. ``model.zip`` (cloudpickled
entries, code on load) is kept for resuming training only.

An agent without ``policy.safetensors`` (trained before it existed) is read
from its ``model.zip`` without unpickling anything from it: the weights from
its ``policy.pth`` with ``torch.load(..., weights_only=True)`` and the layer
widths from the tensors' shapes (see ``actor_from_model_zip``).
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from formation_env.extras import require
from formation_env.storage.files import atomic_path
from formation_env.storage.reading import check_regular_file, check_zip_sizes

ACTOR_FILE = "policy.safetensors"
"""The actor's weights in an agent's directory."""

ACTOR_FORMAT = "formation-env-actor/1"
"""The ``format`` entry of the file's metadata."""

METADATA_KEY = "formation_env"
"""The metadata entry: ``{"format", "activation", "net_arch"}`` as JSON."""

OBS_DIM, ACTION_DIM = 5, 2

HISTORY_STEP = OBS_DIM + ACTION_DIM
"""The inputs one remembered step adds (``formation_env.agents.history``)."""

THREADS_VARIABLE = "FORMATION_TORCH_THREADS"
"""The environment variable of torch's threads for inference (default 1; 0:
torch's own setting, left as it is)."""


def inference_threads() -> int:
    """The torch threads a policy loaded for inference sets (``THREADS_VARIABLE``).

    Raises:
        ValueError: the variable is not an integer >= 0.
    """
    text = os.environ.get(THREADS_VARIABLE, "").strip()
    if not text:
        return 1
    if not (text.isascii() and text.isdigit()):
        raise ValueError(
            f"{THREADS_VARIABLE} must be an integer >= 0 (torch threads for "
            f"inference; 0 leaves torch's own setting), got {text!r}"
        )
    return int(text)


def set_inference_threads() -> None:
    """Set torch's intra-op threads for inference: one unless asked otherwise.

    A control step runs a tiny MLP; torch's default (a thread per core)
    spends more time handing it between threads than computing it, and on
    a busy machine waits for the cores: ten times slower, or worse, than on
    one thread. ``FORMATION_TORCH_THREADS=N`` sets ``N``
    threads, ``0`` leaves torch's setting as it is. The setting is torch's,
    for the whole process.

    Raises:
        ValueError: ``FORMATION_TORCH_THREADS`` is not an integer >= 0.
    """
    threads = inference_threads()
    if threads:
        import torch

        torch.set_num_threads(threads)


MAX_WEIGHTS_BYTES = 1 << 26
"""The largest weights file read (``policy.safetensors``, an ONNX graph), bytes
(64 MiB; the shipped ones have 20 kB)."""

MAX_MODEL_ZIP_BYTES = 1 << 28
"""The most a ``model.zip`` read for its actor may hold uncompressed, bytes
(256 MiB, summed over the zip directory before anything is extracted)."""


def _layer_keys(count: int) -> list[tuple[str, str]]:
    return [(f"layers.{i}.weight", f"layers.{i}.bias") for i in range(count)]


@dataclass(frozen=True)
class ActorNetwork:
    """The deterministic actor: ``tanh`` hidden layers, then a linear output.

    Args:
        weights: Per layer ``(out, in)`` float32 matrices, the last one the
            output layer ``(2, width)``.
        biases: Per layer ``(out,)`` float32 vectors.
    """

    weights: tuple[Any, ...]
    biases: tuple[Any, ...]

    def __post_init__(self) -> None:
        import torch

        if len(self.weights) != len(self.biases) or len(self.weights) < 1:
            raise ValueError("an actor needs as many weight matrices as biases (>= 1)")
        first = self.weights[0]
        width = int(first.shape[1]) if getattr(first, "ndim", 0) == 2 else OBS_DIM
        if not (width - OBS_DIM) % HISTORY_STEP == 0 or width < OBS_DIM:
            raise ValueError(
                f"layer 0: the network's input must have 5 + 7 K entries (the "
                f"observation and K past steps), got {width}"
            )
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            if not (isinstance(w, torch.Tensor) and isinstance(b, torch.Tensor)):
                raise ValueError(f"layer {i}: weights and bias must be tensors")
            if w.dtype != torch.float32 or b.dtype != torch.float32:
                raise ValueError(f"layer {i}: weights and bias must be float32")
            if w.ndim != 2 or w.shape[1] != width or b.shape != (w.shape[0],):
                raise ValueError(
                    f"layer {i}: weights must be (out, {width}) and bias (out,), got "
                    f"{tuple(w.shape)} and {tuple(b.shape)}"
                )
            if not (bool(torch.isfinite(w).all()) and bool(torch.isfinite(b).all())):
                raise ValueError(f"layer {i}: weights and bias must be finite")
            width = w.shape[0]
        if width != ACTION_DIM:
            raise ValueError(
                f"the output layer must have {ACTION_DIM} rows, got {width}"
            )

    @property
    def input_dim(self) -> int:
        """The input size: 5, or ``5 + 7 K`` for a history agent."""
        return int(self.weights[0].shape[1])

    @property
    def net_arch(self) -> list[int]:
        """The hidden layer widths."""
        return [int(w.shape[0]) for w in self.weights[:-1]]

    def __call__(self, obs: Any, baseline: Any = None) -> np.ndarray:
        """Actions in ``[-1, 1]`` ``(N, 2)`` float32 for normalized ``(N, D)`` float32.

        ``D`` is ``input_dim``: 5, or ``5 + 7 K`` (``formation_env.agents.history``).

        The operations of ``MlpPolicy.predict(deterministic=True)``, in its
        order: ``Linear``, ``Tanh`` per hidden layer, the linear action head,
        then clipped to the action space. With ``baseline`` (``(N, 5)``
        float32: ``obs`` with its error entries zeroed (with a history, every
        entry of ``uncentred_entries``), a ``zero_error``
        agent), those of ``formation_env.agents.feedback.ZeroErrorPolicy``: the
        hidden layers' output on ``baseline`` is subtracted from theirs on
        ``obs`` before the action head (whose bias such an agent holds at
        0), so the output is exactly 0 where ``obs`` is ``baseline``.
        """
        import torch
        from torch.nn import functional

        def hidden(value: Any) -> Any:
            x = torch.as_tensor(value).float()
            for w, b in zip(self.weights[:-1], self.biases[:-1], strict=True):
                x = torch.tanh(functional.linear(x, w, b))
            return x

        with torch.no_grad():
            latent = hidden(obs)
            if baseline is not None:
                latent = latent - hidden(baseline)
            x = functional.linear(latent, self.weights[-1], self.biases[-1])
            out = x.cpu().numpy().reshape(-1, ACTION_DIM)
        return np.clip(out, -1.0, 1.0)

    def save(self, path: str | Path) -> None:
        """Write the weights and the layer widths (atomically)."""
        from safetensors.torch import save_file

        tensors = {}
        for (wk, bk), w, b in zip(
            _layer_keys(len(self.weights)), self.weights, self.biases, strict=True
        ):
            tensors[wk], tensors[bk] = w.contiguous(), b.contiguous()
        # One metadata entry: safetensors writes several in no fixed order.
        header = {
            "format": ACTOR_FORMAT,
            "activation": "tanh",
            "net_arch": self.net_arch,
        }
        metadata = {METADATA_KEY: json.dumps(header, sort_keys=True)}
        with atomic_path(path) as tmp:
            save_file(tensors, str(tmp), metadata=metadata)

    @classmethod
    def load(cls, path: str | Path) -> ActorNetwork:
        """Read ``policy.safetensors`` (no code runs: raw tensors and JSON).

        Loading it for inference sets torch's threads
        (``set_inference_threads``).

        Raises:
            ValueError: the file is not an actor file, naming it, or
                ``FORMATION_TORCH_THREADS`` is not an integer >= 0.
        """
        try:
            require("rl", "torch", "safetensors", what=f"reading {path}")
        except ImportError as error:
            raise ValueError(str(error)) from error
        set_inference_threads()
        from safetensors import safe_open

        check_regular_file(path, "actor file", MAX_WEIGHTS_BYTES)
        try:
            with safe_open(str(path), framework="pt") as handle:
                metadata = handle.metadata() or {}
                keys = set(handle.keys())
                tensors = {k: handle.get_tensor(k) for k in keys}
        except Exception as error:  # safetensors raises its own kinds
            raise ValueError(
                f"{path} is not a readable safetensors file: {error}"
            ) from None
        try:
            header = json.loads(metadata.get(METADATA_KEY, "null"))
        except json.JSONDecodeError:
            header = None
        if not (
            isinstance(header, dict)
            and header.get("format") == ACTOR_FORMAT
            and header.get("activation") == "tanh"
        ):
            raise ValueError(
                f"{path}: its metadata {METADATA_KEY!r} must name the format "
                f"{ACTOR_FORMAT!r} and the activation 'tanh', got {metadata}"
            )
        count = len(keys) // 2
        expected = {k for pair in _layer_keys(count) for k in pair}
        if keys != expected:
            raise ValueError(
                f"{path}: tensors must be layers.0.weight, layers.0.bias, ...; got "
                f"{sorted(keys)}"
            )
        pairs = _layer_keys(count)
        try:
            return cls(
                tuple(tensors[w] for w, _ in pairs), tuple(tensors[b] for _, b in pairs)
            )
        except ValueError as error:
            raise ValueError(f"{path}: {error}") from None

    @classmethod
    def from_state_dict(cls, state: dict[str, Any], origin: str) -> ActorNetwork:
        """The actor of an ``MlpPolicy`` state dict (tanh hidden layers).

        Raises:
            ValueError: the keys or shapes are not those of an ``MlpPolicy``.
        """
        hidden = sorted(
            int(k.split(".")[2])
            for k in state
            if k.startswith("mlp_extractor.policy_net.") and k.endswith(".weight")
        )
        if hidden != list(range(0, 2 * len(hidden), 2)):
            raise ValueError(
                f"{origin}: not an MlpPolicy (policy_net layers {hidden}, expected "
                "0, 2, 4, ... of Linear/Tanh pairs)"
            )
        try:
            weights = [state[f"mlp_extractor.policy_net.{i}.weight"] for i in hidden]
            biases = [state[f"mlp_extractor.policy_net.{i}.bias"] for i in hidden]
            weights.append(state["action_net.weight"])
            biases.append(state["action_net.bias"])
        except KeyError as error:
            raise ValueError(f"{origin}: no {error.args[0]} in the policy") from None
        try:
            return cls(
                tuple(w.detach().clone() for w in weights),
                tuple(b.detach().clone() for b in biases),
            )
        except (AttributeError, ValueError) as error:
            raise ValueError(f"{origin}: {error}") from None

    @classmethod
    def from_sb3(cls, model: Any) -> ActorNetwork:
        """The actor of a stable-baselines3 PPO model in memory (tanh ``MlpPolicy``)."""
        import torch

        policy = model.policy
        if policy.activation_fn is not torch.nn.Tanh:
            raise ValueError(
                f"only tanh actors are stored, got {policy.activation_fn.__name__}"
            )
        return cls.from_state_dict(policy.state_dict(), "the model's policy")


def actor_from_model_zip(path: str | Path) -> ActorNetwork:
    """The actor of an SB3 ``model.zip``, read without unpickling its entries.

    The archive's directory is checked first (``MAX_MODEL_ZIP_BYTES``
    uncompressed in all: a zip bomb is refused unread). The weights come
    from the archive's ``policy.pth`` by
    ``torch.load(weights_only=True)`` (tensors only; a pickled object is
    refused); ``data`` is read as JSON only to refuse a non-tanh activation
    (a serialized ``activation_fn`` is never deserialized).

    Loading it for inference sets torch's threads (``set_inference_threads``).

    Raises:
        ValueError: the archive is not an SB3 model, naming the file.
    """
    import torch

    set_inference_threads()

    check_regular_file(path, "model", MAX_MODEL_ZIP_BYTES)
    try:
        with zipfile.ZipFile(path) as archive:
            check_zip_sizes(archive, str(path), MAX_MODEL_ZIP_BYTES)
            data = json.loads(archive.read("data"))
            state = torch.load(
                io.BytesIO(archive.read("policy.pth")),
                map_location="cpu",
                weights_only=True,
            )
    except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError) as error:
        raise ValueError(f"{path} is not a loadable PPO model: {error}") from None
    except Exception as error:  # weights_only refuses pickled objects
        raise ValueError(
            f"{path}: policy.pth holds more than tensors, refused: {error}"
        ) from None
    kwargs = data.get("policy_kwargs") if isinstance(data, dict) else None
    if isinstance(kwargs, dict) and "activation_fn" in kwargs:
        raise ValueError(
            f"{path}: the policy sets activation_fn; only tanh actors are read"
        )
    if not isinstance(state, dict):
        raise ValueError(f"{path}: policy.pth is not a state dict")
    return ActorNetwork.from_state_dict(state, str(path))
