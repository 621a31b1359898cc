"""Training PPO followers on the batched formation env, with checkpoints and resume.

One PPO policy (stable-baselines3) drives every follower: each slot of the
``FormationVecEnv`` is one (formation, follower). Observations (and, for
learning only, rewards) are normalized by ``VecNormalize``; the reported
metric is always the paper's cost ``J``. Every ``checkpoint_every`` steps the
model (with its optimizer state), the normalization statistics and the step
count are written to ``OUT/checkpoints`` (atomically), so ``resume=True``
carries a killed run on to the same total number of steps.
"""

from __future__ import annotations

import json
import math
import shlex
import sys
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import yaml

from formation_env.files import atomic_path, atomic_write_text

from .policy import MODEL_FILE, PolicyHead, save_head

KEEP_CHECKPOINTS = 3
"""How many of the newest checkpoints a run keeps."""

CONFIG_DIR = Path(__file__).resolve().parent / "config"
"""Hyperparameter files, one per scenario family (``config/NAME.yaml``)."""


@dataclass(frozen=True)
class TrainConfig:
    """PPO hyperparameters and the training set-up (one YAML file per family)."""

    kind: str = "ppo"
    residual_scale: float = 0.3
    num_formations: int = 32
    scenario_options: dict[str, Any] = field(default_factory=dict)
    n_steps: int = 128
    batch_size: int = 2048
    n_epochs: int = 5
    learning_rate: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    net_arch: tuple[int, ...] = (64, 64)
    log_std_init: float = -1.0
    norm_reward: bool = True
    clip_obs: float = 10.0
    checkpoint_every: int = 100_000
    prefetch: bool = True

    def __post_init__(self) -> None:
        PolicyHead(kind=self.kind, residual_scale=self.residual_scale)
        for name in (
            "num_formations",
            "n_steps",
            "batch_size",
            "n_epochs",
            "checkpoint_every",
        ):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
                raise ValueError(
                    f"config {name} must be a positive integer, got {value!r}"
                )
        for name, low, high, closed in (
            ("learning_rate", 0.0, math.inf, False),
            ("gamma", 0.0, 1.0, False),
            ("gae_lambda", 0.0, 1.0, True),
            ("clip_range", 0.0, math.inf, False),
            ("ent_coef", 0.0, math.inf, True),
            ("vf_coef", 0.0, math.inf, True),
            ("max_grad_norm", 0.0, math.inf, False),
            ("clip_obs", 0.0, math.inf, False),
            ("log_std_init", -math.inf, math.inf, False),
        ):
            value = getattr(self, name)
            number = isinstance(value, (int, float)) and not isinstance(value, bool)
            inside = number and math.isfinite(value) and value <= high
            inside = inside and (value >= low if closed else value > low)
            if not inside:
                bounds = (
                    "a finite number"
                    if low == -math.inf
                    else f"a number {'>=' if closed else '>'} {low:g}"
                    + (f" and <= {high:g}" if math.isfinite(high) else "")
                )
                hint = " (YAML reads 3e-4 as text: write 3.0e-4)" * isinstance(
                    value, str
                )
                raise ValueError(f"config {name} must be {bounds}, got {value!r}{hint}")
        for flag in ("norm_reward", "prefetch"):
            if not isinstance(getattr(self, flag), bool):
                raise ValueError(
                    f"config {flag} must be true or false, got {getattr(self, flag)!r}"
                )
        if not self.net_arch or not all(
            isinstance(w, int) and not isinstance(w, bool) and w > 0
            for w in self.net_arch
        ):
            raise ValueError(
                "config net_arch must be a list of positive layer widths, e.g. "
                f"[64, 64], got {list(self.net_arch)!r}"
            )
        if not isinstance(self.scenario_options, dict):
            raise ValueError(
                "config scenario_options must be a mapping of scenario options, got "
                f"{self.scenario_options!r}"
            )

    @classmethod
    def from_yaml(cls, path: str | Path, **overrides: Any) -> TrainConfig:
        """Read a config file (``yaml.safe_load``); unknown keys are refused."""
        path = Path(path)
        try:
            raw = yaml.safe_load(path.read_text()) or {}
        except (OSError, yaml.YAMLError) as error:
            raise ValueError(f"cannot read the config {path}: {error}") from error
        if not isinstance(raw, dict):
            raise ValueError(f"{path} must hold a mapping of hyperparameters")
        raw.update({k: v for k, v in overrides.items() if v is not None})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(raw) - known)
        if unknown:
            raise ValueError(
                f"{path}: unknown key(s) {unknown}; the keys are {sorted(known)}"
            )
        if "net_arch" in raw:
            arch = raw["net_arch"]
            if not isinstance(arch, list):
                raise ValueError(
                    f"{path}: net_arch must be a list of layer widths, e.g. [64, 64], "
                    f"got {arch!r}"
                )
            raw["net_arch"] = tuple(arch)
        try:
            return cls(**raw)
        except ValueError as error:
            raise ValueError(f"{path}: {error}") from None


def config_for(scenario: str, config: str | Path | None = None) -> Path:
    """The config file: ``config`` if given, else ``agents/config/SCENARIO.yaml``."""
    if config is not None:
        return Path(config)
    path = CONFIG_DIR / f"{scenario}.yaml"
    if not path.is_file():
        options = sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))
        raise ValueError(
            f"no hyperparameter file for scenario {scenario!r} in {CONFIG_DIR}; "
            f"there are {options}; pass --config FILE"
        )
    return path


def _save_checkpoint(model: Any, venv: Any, directory: Path) -> Path:
    """Model + optimizer, normalization statistics and step count, atomically."""
    directory.mkdir(parents=True, exist_ok=True)
    steps = int(model.num_timesteps)
    stem = directory / f"step_{steps:010d}"
    with atomic_path(str(stem) + ".zip") as tmp:
        model.save(tmp)
    with atomic_path(str(stem) + ".pkl") as tmp:
        venv.save(tmp)
    atomic_write_text(
        directory / "latest.json", json.dumps({"steps": steps, "stem": stem.name})
    )
    for old in sorted(directory.glob("step_*.zip"))[:-KEEP_CHECKPOINTS]:
        old.unlink()
        old.with_suffix(".pkl").unlink(missing_ok=True)
    return stem


def latest_checkpoint(directory: Path) -> tuple[int, Path] | None:
    """The step count and path stem of the newest complete checkpoint, if any."""
    marker = directory / "latest.json"
    if not marker.is_file():
        return None
    info = json.loads(marker.read_text())
    stem = directory / info["stem"]
    if not (Path(str(stem) + ".zip").is_file() and Path(str(stem) + ".pkl").is_file()):
        return None
    return int(info["steps"]), stem


@dataclass(frozen=True)
class TrainResult:
    """What a training run produced."""

    out: Path
    timesteps: int
    seconds: float


def make_vec_env(
    scenario: str,
    config: TrainConfig,
    seed: int,
    scenario_options: dict[str, Any] | None = None,
) -> Any:
    """The training VecEnv: formations of ``scenario``, residual actions if asked."""
    from formation_env.prefetch import PrefetchError

    from .vec_env import FormationVecEnv

    options = dict(config.scenario_options)
    options.update(scenario_options or {})
    try:
        venv: Any = FormationVecEnv(
            config.num_formations,
            scenario,
            options,
            seed=seed,
            prefetch=config.prefetch,
        )
    except PrefetchError:  # noise draws from the generators too: draw in place
        venv = FormationVecEnv(config.num_formations, scenario, options, seed=seed)
    if config.kind == "ppo-residual":
        from .residual import ResidualActions

        venv = ResidualActions(
            venv, PolicyHead(kind=config.kind, residual_scale=config.residual_scale)
        )
    return venv


def train(
    scenario: str = "random",
    timesteps: int = 1_000_000,
    out: str | Path = "runs/ppo",
    *,
    seed: int = 0,
    config: str | Path | None = None,
    resume: bool = False,
    progress: bool = True,
    kind: str | None = None,
    scenario_options: dict[str, Any] | None = None,
    command: str | None = None,
) -> TrainResult:
    """Train PPO followers and write a trained agent to ``out``.

    Args:
        scenario: The training scenario (``paper`` is held out by convention).
        timesteps: Total env steps (agent-slot steps) of the run.
        out: Output directory: ``model.zip``, ``policy.json``, ``train.json``,
            ``checkpoints/``, ``tensorboard/``.
        seed: Seeds PPO and the envs.
        config: A hyperparameter YAML file (default ``agents/config/SCENARIO.yaml``).
        resume: Carry on from the newest checkpoint in ``out``.
        progress: Show a progress bar.
        kind: Override the config's ``kind`` (``ppo`` or ``ppo-residual``).
        scenario_options: Extra scenario options.
        command: The command line to record in ``train.json``.
    """
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    if not isinstance(timesteps, int) or timesteps <= 0:
        raise ValueError(f"timesteps must be a positive integer, got {timesteps!r}")
    cfg = TrainConfig.from_yaml(config_for(scenario, config), kind=kind)
    out = Path(out)
    checkpoints = out / "checkpoints"
    found = latest_checkpoint(checkpoints) if resume else None
    if resume and found is None:
        raise FileNotFoundError(f"--resume: no checkpoint in {checkpoints}")
    if not resume and (out / MODEL_FILE).exists():
        raise FileExistsError(
            f"{out} already holds a trained agent; use --resume or another --out"
        )
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)

    done = found[0] if found else 0
    venv: Any = VecMonitor(make_vec_env(scenario, cfg, seed + done, scenario_options))
    if found:
        venv = VecNormalize.load(str(found[1]) + ".pkl", venv)
        model = PPO.load(str(found[1]) + ".zip", env=venv, device="cpu")
    else:
        venv = VecNormalize(
            venv,
            norm_obs=True,
            norm_reward=cfg.norm_reward,
            clip_obs=cfg.clip_obs,
            gamma=cfg.gamma,
        )
        model = PPO(
            "MlpPolicy",
            venv,
            n_steps=cfg.n_steps,
            batch_size=cfg.batch_size,
            n_epochs=cfg.n_epochs,
            learning_rate=cfg.learning_rate,
            gamma=cfg.gamma,
            gae_lambda=cfg.gae_lambda,
            clip_range=cfg.clip_range,
            ent_coef=cfg.ent_coef,
            vf_coef=cfg.vf_coef,
            max_grad_norm=cfg.max_grad_norm,
            policy_kwargs={
                "net_arch": list(cfg.net_arch),
                "log_std_init": cfg.log_std_init,
            },
            tensorboard_log=str(out / "tensorboard"),
            seed=seed,
            device="cpu",
            verbose=0,
        )

    class Checkpoints(BaseCallback):
        """Save after an update, once ``checkpoint_every`` steps have passed."""

        def __init__(self) -> None:
            super().__init__()
            self.last = done

        def _on_rollout_start(self) -> None:
            if self.model.num_timesteps - self.last >= cfg.checkpoint_every:
                _save_checkpoint(self.model, venv, checkpoints)
                self.last = self.model.num_timesteps

        def _on_step(self) -> bool:
            return True

    start = time.perf_counter()
    remaining = timesteps - done
    if remaining > 0:
        model.learn(
            total_timesteps=remaining,
            callback=Checkpoints(),
            reset_num_timesteps=not found,
            progress_bar=progress,
            tb_log_name="ppo",
        )
    seconds = time.perf_counter() - start
    _save_checkpoint(model, venv, checkpoints)

    with atomic_path(out / MODEL_FILE) as tmp:
        model.save(tmp)
    stats = venv.obs_rms
    save_head(
        out,
        PolicyHead(
            kind=cfg.kind,
            residual_scale=cfg.residual_scale,
            obs_mean=tuple(float(x) for x in stats.mean),
            obs_var=tuple(float(x) for x in stats.var),
            clip_obs=float(venv.clip_obs),
            epsilon=float(venv.epsilon),
        ),
    )
    record = {
        "command": command or " ".join(shlex.quote(a) for a in sys.argv),
        "scenario": scenario,
        "seed": seed,
        "timesteps": int(model.num_timesteps),
        "requested_timesteps": timesteps,
        "train_seconds_this_run": round(seconds, 1),
        "config": {
            k: list(v) if isinstance(v, tuple) else v for k, v in asdict(cfg).items()
        },
    }
    previous = out / "train.json"
    if found and previous.is_file():
        record["earlier_runs"] = json.loads(previous.read_text()).get(
            "earlier_runs", []
        ) + [json.loads(previous.read_text()).get("train_seconds_this_run")]
    atomic_write_text(previous, json.dumps(record, indent=2))
    venv.close()
    return TrainResult(out=out, timesteps=int(model.num_timesteps), seconds=seconds)
