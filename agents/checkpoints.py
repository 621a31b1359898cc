"""A training run's checkpoints: what they hold, finding one that loads, pruning.

A checkpoint ``OUT/checkpoints/step_NNNNNNNNNN`` is taken at a rollout
boundary (before a rollout's first step) and is three files:

- ``.zip``: the SB3 model with its optimizer state, the last observations
  and the step count (``model.save``);
- ``.pkl``: the ``VecNormalize`` statistics (``VecNormalize.save``);
- ``.state.pkl``: everything else the run's next steps depend on: the
  batched env's state (poses, clocks, tables, each formation's generator),
  the running return of reward normalization, the residual wrapper's last
  observations, and the torch, numpy and Python generators.

So a run resumed from any checkpoint takes exactly the steps of one that was
never stopped, and ends in the same model bit for bit. ``latest.json`` names
the newest; ``run.json`` holds the run's set-up (checked on ``--resume``)
and the commands that ran it. The three files of a checkpoint are pickles:
``formation train --resume`` loads them only with ``--trust-pickles``, for
a run one made (README, "What is safe to load"); the JSON files are read by
``formation_env.storage.reading``'s rules.
"""

from __future__ import annotations

import contextlib
import json
import pickle
import random
import re
import shlex
import shutil
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from formation_env.scenarios.builtin import is_scenario_file
from formation_env.storage.files import atomic_path, atomic_write_text
from formation_env.storage.output_folder import claimed_output
from formation_env.storage.reading import InputFileError, load_json, shorten

KEEP_CHECKPOINTS = 3
"""How many of the newest checkpoints a run keeps."""

LATEST_FILE = "latest.json"
RUN_FILE = "run.json"
STEM = re.compile(r"^step_(\d{10})$")
SUFFIXES = (".zip", ".pkl", ".state.pkl")


TRAIN_COMMAND = "formation train"
"""The command that marks a training run's folder (every trainer's)."""

LEGACY_LOCK = ".lock"
"""The empty lock file earlier versions left in a run's folder (removed)."""


@contextlib.contextmanager
def training_folder(
    out: Path, scenario: str, config: str | Path | None = None
) -> Iterator[str]:
    """Hold ``out``'s lock for a training run, and mark it as ``formation train``'s.

    ``out`` must be absent, empty or an earlier run's folder (marked), and
    apart from the scenario file and the config; the block gets which of
    ``"absent"``, ``"empty"`` and ``"ours"`` it was (``claimed_output``).

    Raises:
        formation_env.storage.output_folder.OutputRefused: another folder, or another
            command holds its lock.
    """
    inputs = [("--config", config)] if config is not None else []
    if is_scenario_file(scenario):
        inputs.append(("scenario file", scenario))
    with claimed_output(out, TRAIN_COMMAND, inputs) as state:
        legacy = Path(out) / LEGACY_LOCK
        if state == "ours" and legacy.is_file() and legacy.stat().st_size == 0:
            legacy.unlink()  # the lock file earlier versions left in the folder
        yield state


def recorded_command(command: str | None) -> str:
    """The command line a run records: ``command``, else this process's own."""
    return command or " ".join(shlex.quote(a) for a in sys.argv)


def check_timesteps(timesteps: Any) -> None:
    """Refuse a budget other than a positive integer (``--timesteps``).

    Raises:
        ValueError: naming the value.
    """
    if not isinstance(timesteps, int) or isinstance(timesteps, bool) or timesteps <= 0:
        raise ValueError(f"timesteps must be a positive integer, got {timesteps!r}")


def clear_earlier_run(
    out: Path, outputs: list[Path], overwrite: bool, resumable: bool = False
) -> None:
    """Refuse to start over an earlier run's ``outputs``; remove them if asked.

    Only those of ``outputs`` that exist (the trainer's own files) go:
    anything else in ``out`` stays.

    Raises:
        FileExistsError: some of ``outputs`` exist, and not ``overwrite``.
    """
    old = [path for path in outputs if path.exists()]
    if not old:
        return
    if not overwrite:
        how = "--resume to carry it on, " if resumable else ""
        raise FileExistsError(
            f"{out} already holds a run ({', '.join(p.name for p in old)}); use "
            f"{how}--overwrite to start over, or another --out"
        )
    for path in old:
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink()


def stem_name(steps: int) -> str:
    """The file stem of the checkpoint at ``steps``."""
    return f"step_{steps:010d}"


def checkpoint_files(stem: Path) -> list[Path]:
    """The files of a checkpoint stem (model, normalization, state)."""
    return [Path(str(stem) + suffix) for suffix in SUFFIXES]


def _steps_of(name: str) -> int | None:
    match = STEM.match(name)
    return int(match.group(1)) if match else None


def existing_checkpoints(directory: Path) -> list[tuple[int, Path]]:
    """Every checkpoint whose files are all there, newest first."""
    found = []
    for model in directory.glob("step_*.zip"):
        steps = _steps_of(model.name[: -len(".zip")])
        stem = model.with_suffix("")
        if steps is not None and all(f.is_file() for f in checkpoint_files(stem)):
            found.append((steps, stem))
    return sorted(found, reverse=True)


def read_latest(directory: Path) -> tuple[int | None, str | None]:
    """The step count ``latest.json`` names, or ``(None, why not)``."""
    marker = directory / LATEST_FILE
    if not marker.is_file():
        return None, f"no {marker}"
    try:
        info = load_json(marker, "checkpoint marker")
    except InputFileError as error:
        return None, str(error)
    if not isinstance(info, dict) or not isinstance(info.get("stem"), str):
        return None, f"{marker} must be an object with a 'stem', got {shorten(info)}"
    steps = _steps_of(info["stem"])
    if steps is None or info.get("steps") != steps:
        return None, (
            f"{marker}: stem {shorten(info['stem'])} and steps "
            f"{shorten(info.get('steps'))} do "
            "not name a checkpoint (step_NNNNNNNNNN and its step count)"
        )
    return steps, None


def candidates(directory: Path) -> tuple[list[tuple[int, Path]], list[str]]:
    """Checkpoints to resume from, best first, and what was wrong on the way.

    The one ``latest.json`` names comes first when its files are there; then
    every other complete checkpoint, newest first (a missing or broken
    ``latest.json`` hides none of them).
    """
    notes = []
    found = existing_checkpoints(directory)
    steps, problem = read_latest(directory)
    if problem is not None:
        if found:
            notes.append(problem)
    elif all(s != steps for s, _ in found):
        notes.append(
            f"{directory / LATEST_FILE} names step {steps}, whose files are missing"
        )
    else:
        found.sort(key=lambda entry: (entry[0] != steps, -entry[0]))
    return found, notes


@dataclass(frozen=True)
class RunRecord:
    """A run's set-up, checked on resume, and the commands that ran it."""

    setup: dict[str, Any]
    commands: list[dict[str, Any]]

    @classmethod
    def read(cls, directory: Path) -> RunRecord | None:
        """``run.json`` of a checkpoint directory, or None if there is none.

        Raises:
            ValueError: the file is there but not a run record, naming it.
        """
        path = directory / RUN_FILE
        if not path.is_file():
            return None
        raw = load_json(path, "run record")  # an InputFileError is a ValueError
        if not (
            isinstance(raw, dict)
            and isinstance(raw.get("setup"), dict)
            and isinstance(raw.get("commands"), list)
        ):
            raise ValueError(f"{path} must be an object with 'setup' and 'commands'")
        return cls(raw["setup"], raw["commands"])

    def write(self, directory: Path) -> None:
        """Write ``run.json`` (atomically)."""
        atomic_write_text(
            directory / RUN_FILE,
            json.dumps({"setup": self.setup, "commands": self.commands}, indent=2),
        )

    def mismatch(self, setup: dict[str, Any]) -> list[str]:
        """What differs between the recorded set-up and ``setup``."""
        keys = sorted(set(self.setup) | set(setup))
        return [
            f"{key} was {self.setup.get(key)!r}, now {setup.get(key)!r}"
            for key in keys
            if self.setup.get(key) != setup.get(key)
        ]


# ------------------------------------------------------------ the state


def _chain(venv: Any) -> tuple[Any, Any, Any, Any]:
    """``(VecNormalize, VecMonitor, ResidualActions or None, FormationVecEnv)``.

    The wrappers between the monitor and the formations (``ResidualActions``,
    ``RootErrorReward``, in any order) are walked one by one: a wrapper
    forwards attribute reads to what it wraps, but not writes, so the state
    is put back on the object that holds it.
    """
    from .residual import ResidualActions

    monitor = venv.venv
    inner, residual = monitor.venv, None
    while "venv" in vars(inner):  # a VecEnvWrapper
        if isinstance(inner, ResidualActions):
            residual = inner
        inner = inner.venv
    return venv, monitor, residual, inner


def _history_wrapper(venv: Any) -> Any:
    """The ``HistoryFeatures`` between the monitor and the formations, or None."""
    inner = venv.venv.venv
    while "venv" in vars(inner):
        if type(inner).__name__ == "HistoryFeatures":
            return inner
        inner = inner.venv
    return None


def run_state(venv: Any) -> dict[str, Any]:
    """What the run's next steps depend on beyond the model and the statistics."""
    import torch

    normalize, monitor, residual, formation = _chain(venv)
    history = _history_wrapper(venv)
    return {
        "rng": {
            "torch": torch.get_rng_state(),
            "numpy": np.random.get_state(),
            "python": random.getstate(),
        },
        "normalize": {  # the last two exist once the env has stepped
            name: getattr(normalize, name)
            for name in ("returns", "old_obs", "old_reward")
            if hasattr(normalize, name)
        },
        "monitor": {
            "episode_returns": monitor.episode_returns,
            "episode_lengths": monitor.episode_lengths,
            "episode_count": monitor.episode_count,
        },
        "residual_obs": None if residual is None else residual._obs,
        **({"history": history.state()} if history is not None else {}),
        "formation_seeds": formation._formation_seeds,
        "batch": formation.batch.snapshot(),
    }


def restore_run_state(venv: Any, state: dict[str, Any]) -> None:
    """Put ``run_state``'s values back (after the model is loaded: it reseeds)."""
    import torch

    normalize, monitor, residual, formation = _chain(venv)
    formation.batch.restore(state["batch"])
    formation._formation_seeds = state["formation_seeds"]
    if residual is not None:
        residual._obs = state["residual_obs"]
    history = _history_wrapper(venv)
    if history is not None:
        history.restore(state["history"])
    for name, value in state["monitor"].items():
        setattr(monitor, name, value)
    for name, value in state["normalize"].items():
        setattr(normalize, name, value)
    torch.set_rng_state(state["rng"]["torch"])
    np.random.set_state(state["rng"]["numpy"])
    random.setstate(state["rng"]["python"])


def save_checkpoint(model: Any, venv: Any, directory: Path) -> Path:
    """Write a checkpoint at the model's step count (atomically); prune old ones.

    Never removes the checkpoint written now (the one ``latest.json``
    names); keeps ``KEEP_CHECKPOINTS`` in all.
    """
    directory.mkdir(parents=True, exist_ok=True)
    steps = int(model.num_timesteps)
    stem = directory / stem_name(steps)
    state_file = checkpoint_files(stem)[2]
    with atomic_path(state_file) as tmp:
        with open(tmp, "wb") as file:
            pickle.dump(
                {"steps": steps, **run_state(venv)}, file, pickle.HIGHEST_PROTOCOL
            )
    with atomic_path(str(stem) + ".zip") as tmp:
        model.save(tmp)
    with atomic_path(str(stem) + ".pkl") as tmp:
        venv.save(tmp)
    atomic_write_text(
        directory / LATEST_FILE, json.dumps({"steps": steps, "stem": stem.name})
    )
    older = [s for s in existing_checkpoints(directory) if s[1] != stem]
    for _, old in older[KEEP_CHECKPOINTS - 1 :]:
        for path in checkpoint_files(old):
            path.unlink(missing_ok=True)
    return stem


def load_checkpoint(
    directory: Path, venv: Any, algorithm: Any
) -> tuple[Any, Any, int, Path, list[str]]:
    """The newest checkpoint that loads: ``(model, VecNormalize, steps, stem, notes)``.

    Each candidate is loaded whole (model, statistics, state) and its step
    count checked against the model's own; one that fails is skipped with a
    note naming its file and the error.

    Args:
        directory: ``OUT/checkpoints``.
        venv: The ``VecMonitor`` to wrap in the loaded ``VecNormalize``.
        algorithm: The SB3 class (``PPO``).

    Raises:
        FileNotFoundError: no checkpoint loads (the notes say why).
    """
    from stable_baselines3.common.vec_env import VecNormalize

    found, notes = candidates(directory)
    for steps, stem in found:
        model_file, stats_file, state_file = checkpoint_files(stem)
        try:
            with open(state_file, "rb") as file:
                state = pickle.load(file)
            if not isinstance(state, dict) or state.get("steps") != steps:
                raise ValueError(f"{state_file} is not the state of step {steps}")
        except Exception as error:  # truncated or foreign pickles raise anything
            notes.append(f"skipped {state_file}: {error}")
            continue
        try:
            normalize = VecNormalize.load(str(stats_file), venv)
        except Exception as error:
            notes.append(f"skipped {stats_file}: {error}")
            continue
        try:
            model = algorithm.load(
                str(model_file), env=normalize, device="cpu", force_reset=False
            )
        except Exception as error:
            notes.append(f"skipped {model_file}: {error}")
            continue
        if int(model.num_timesteps) != steps:
            notes.append(
                f"skipped {model_file}: the model is at step {model.num_timesteps}, "
                f"its name says {steps}"
            )
            continue
        restore_run_state(normalize, state)
        return model, normalize, steps, stem, notes
    why = "; ".join(notes) if notes else "there is none"
    raise FileNotFoundError(f"--resume: no checkpoint in {directory} loads ({why})")
