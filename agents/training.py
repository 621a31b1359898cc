"""Training PPO followers on the batched formation env, with checkpoints and resume.

One PPO policy (stable-baselines3) drives every follower: each slot of the
``FormationVecEnv`` is one (formation, follower). Observations (and, for
learning only, rewards) are normalized by ``VecNormalize``; the reported
metric is always the paper's cost ``J``. Every ``checkpoint_every`` steps the
model (with its optimizer state), the normalization statistics and the rest
of the run's state are written to ``OUT/checkpoints`` at a rollout boundary
(atomically; ``formation_env.agents.checkpoints``), so ``resume=True`` carries a run
killed
at any moment on to the model an uninterrupted run ends in, bit for bit.
"""

from __future__ import annotations

import contextlib
import json
import math
import signal
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from formation_env.config import split_options
from formation_env.storage.files import (
    atomic_path,
    atomic_write_text,
    remove_stale_temporaries,
)
from formation_env.storage.reading import shorten

from .checkpoints import (
    RUN_FILE,
    RunRecord,
    candidates,
    check_timesteps,
    clear_earlier_run,
    load_checkpoint,
    recorded_command,
    save_checkpoint,
    training_folder,
)
from .history import check_history
from .network import ACTOR_FILE, ActorNetwork
from .policy import (
    MODEL_FILE,
    POLICY_FILE,
    PolicyHead,
    check_feedback_options,
    save_head,
)
from .recipe import CONFIG_DIR, MAX_FORMATIONS, Recipe, check_layer_widths

RESUME_NEEDS_TRUST = (
    "--resume loads the run's checkpoints (checkpoints/step_*.zip, .pkl, "
    ".state.pkl), which are pickles: they run code when loaded. Resume only a "
    "run you made, with --trust-pickles (trust_pickles=True in Python)"
)
"""The refusal of ``resume`` without ``trust_pickles``."""

OUTPUTS = (MODEL_FILE, POLICY_FILE, ACTOR_FILE, "train.json")
"""The trained agent's files in ``out``."""

MAX_ROLLOUT = 1 << 18
"""The most formation steps of a PPO rollout (``n_steps * num_formations``):
the rollout buffer holds a row per follower of each (at most 11 followers,
about 150 MB)."""


FEEDBACK_DEFAULTS = {"ppo": True, "ppo-residual": False}
"""``feedforward`` and ``zero_error_feedback`` of a recipe that leaves them
null, by kind (``ppo-residual``: its RH-LF base feeds the reference forward
already)."""


@dataclass(frozen=True)
class TrainConfig(Recipe):
    """PPO hyperparameters and the training set-up (one YAML file per family).

    ``TrainConfig.from_yaml(path, kind=...)`` reads one
    (``formation_env.agents.recipe``).
    """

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
    log_std_final: float | None = None
    error_root_weight: float = 0.0
    feedforward: bool | None = None
    zero_error_feedback: bool | None = None
    norm_reward: bool = True
    clip_obs: float = 10.0
    checkpoint_every: int = 100_000
    prefetch: bool = True
    history: int = 0

    def __post_init__(self) -> None:
        check_history(self.history, "config history")
        if self.history and self.kind != "ppo":
            raise ValueError(
                f"config history is for the ppo kind only, got history "
                f"{self.history} with kind {self.kind!r}"
            )
        for flag in ("feedforward", "zero_error_feedback"):
            value = getattr(self, flag)
            if value is None:  # the kind's default
                object.__setattr__(self, flag, FEEDBACK_DEFAULTS.get(self.kind, False))
            elif not isinstance(value, bool):
                raise ValueError(
                    f"config {flag} must be true, false or null (the kind's "
                    f"default), got {shorten(value)}"
                )
        try:
            check_feedback_options(
                self.kind, self.feedforward, self.zero_error_feedback
            )
        except ValueError as error:
            raise ValueError(
                "config " + str(error).replace("zero_error", "zero_error_feedback")
            ) from None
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
                    f"config {name} must be a positive integer, got {shorten(value)}"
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
            ("error_root_weight", 0.0, math.inf, True),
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
                raise ValueError(
                    f"config {name} must be {bounds}, got {shorten(value)}{hint}"
                )
        final = self.log_std_final
        if final is not None and not (
            isinstance(final, (int, float))
            and not isinstance(final, bool)
            and math.isfinite(final)
        ):
            raise ValueError(
                "config log_std_final must be a finite number (the log std the "
                f"action noise is annealed to) or null, got {shorten(final)}"
            )
        for flag in ("norm_reward", "prefetch"):
            if not isinstance(getattr(self, flag), bool):
                raise ValueError(
                    f"config {flag} must be true or false, got "
                    f"{shorten(getattr(self, flag))}"
                )
        if self.num_formations > MAX_FORMATIONS:
            raise ValueError(
                f"config num_formations must be at most {MAX_FORMATIONS:,}, got "
                f"{self.num_formations:,}"
            )
        rollout = self.n_steps * self.num_formations
        if rollout > MAX_ROLLOUT:
            raise ValueError(
                f"config n_steps * num_formations must be at most {MAX_ROLLOUT:,} "
                "(formation steps per rollout, each a row per follower in memory), "
                f"got {self.n_steps:,} * {self.num_formations:,} = {rollout:,}"
            )
        check_layer_widths("net_arch", self.net_arch)
        if not isinstance(self.scenario_options, dict):
            raise ValueError(
                "config scenario_options must be a mapping of scenario options, got "
                f"{shorten(self.scenario_options)}"
            )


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


def scenario_defaults(scenario: str) -> dict[str, Any]:
    """The ``scenario_options`` of ``agents/config/SCENARIO.yaml`` ({} if none).

    The RLlib backend trains with them too, so that agents of both backends
    compare; the file is read and checked as ``formation train`` reads it.

    Raises:
        ValueError: the file is there but not a valid recipe.
    """
    path = CONFIG_DIR / f"{scenario}.yaml"
    if not path.is_file():
        return {}
    return dict(TrainConfig.from_yaml(path).scenario_options)


def latest_checkpoint(directory: Path) -> tuple[int, Path] | None:
    """The step count and path stem of the newest complete checkpoint, if any.

    The one ``latest.json`` names if its files are all there, else the
    newest complete one (``formation_env.agents.checkpoints.candidates``).
    """
    found, _ = candidates(Path(directory))
    return found[0] if found else None


@dataclass(frozen=True)
class TrainResult:
    """What a training run produced."""

    out: Path
    timesteps: int
    seconds: float
    steps_this_run: int = 0
    """The steps this call took (``timesteps`` counts a resumed run's earlier ones)."""


def new_model(
    monitor: Any, cfg: TrainConfig, seed: int, tensorboard_log: str | None = None
) -> tuple[Any, Any]:
    """``VecNormalize`` over ``monitor`` and a fresh PPO of the config on it."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    policy: Any = "MlpPolicy"
    normalize: Any = VecNormalize
    extra: dict[str, Any] = {}
    if cfg.zero_error_feedback:
        from .feedback import UncentredErrorNormalize, ZeroErrorPolicy

        policy, normalize = ZeroErrorPolicy, UncentredErrorNormalize
        if cfg.history:
            extra["history"] = cfg.history
    venv = normalize(
        monitor,
        norm_obs=True,
        norm_reward=cfg.norm_reward,
        clip_obs=cfg.clip_obs,
        gamma=cfg.gamma,
    )
    if cfg.zero_error_feedback and cfg.history:
        venv.history = cfg.history
    model = PPO(
        policy,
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
            **extra,
        },
        tensorboard_log=tensorboard_log,
        seed=seed,
        device="cpu",
        verbose=0,
    )
    return venv, model


def make_vec_env(
    scenario: str,
    config: TrainConfig,
    seed: int,
    scenario_options: dict[str, Any] | None = None,
) -> Any:
    """The training VecEnv: formations of ``scenario``, residual actions if asked.

    A ``ppo-residual`` recipe, or one with ``feedforward``, steps through
    ``ResidualActions``: the network's output is turned into the action by
    the agent's head (``PolicyHead.to_action``), as at inference.

    ``scenario_options`` may hold env options too (``pose_noise``, ``dt``,
    ...: ``formation_env.config.ENV_OPTIONS``), passed to the env as such.
    """
    from formation_env.sim.prefetch import PrefetchError

    from .vec_env import FormationVecEnv

    options = dict(config.scenario_options)
    options.update(scenario_options or {})
    env_options, options = split_options(options)
    try:
        venv: Any = FormationVecEnv(
            config.num_formations,
            scenario,
            options,
            seed=seed,
            prefetch=config.prefetch,
            **env_options,
        )
    except PrefetchError:  # noise draws from the generators too: draw in place
        venv = FormationVecEnv(
            config.num_formations, scenario, options, seed=seed, **env_options
        )
    if config.kind == "ppo-residual" or config.feedforward:
        from .residual import ResidualActions

        venv = ResidualActions(
            venv,
            PolicyHead(
                kind=config.kind,
                residual_scale=config.residual_scale,
                feedforward=bool(config.feedforward),
            ),
        )
    if config.error_root_weight > 0:
        from .reward_shaping import RootErrorReward

        venv = RootErrorReward(venv, venv.get_attr("dt")[0], config.error_root_weight)
    if config.history:
        from .history_env import HistoryFeatures

        venv = HistoryFeatures(venv, head_of(config))
    return venv


def head_of(config: TrainConfig, **statistics: Any) -> PolicyHead:
    """The agent's head of a recipe (``statistics``: the normalization's)."""
    from .history import feature_dim

    dim = feature_dim(config.history)
    statistics.setdefault("obs_mean", (0.0,) * dim)
    statistics.setdefault("obs_var", (1.0,) * dim)
    return PolicyHead(
        kind=config.kind,
        residual_scale=config.residual_scale,
        feedforward=bool(config.feedforward),
        zero_error=bool(config.zero_error_feedback),
        history=config.history,
        **statistics,
    )


def log_std_at(cfg: TrainConfig, steps: int, total: int) -> float | None:
    """The action noise's log std after ``steps`` of ``total`` (None: learned).

    With ``log_std_final`` the log std is not learned: it goes linearly from
    ``log_std_init`` at step 0 to ``log_std_final`` at ``total``.
    """
    if cfg.log_std_final is None:
        return None
    done = min(max(steps / max(total, 1), 0.0), 1.0)
    return cfg.log_std_init + (cfg.log_std_final - cfg.log_std_init) * done


class TrainingInterrupted(KeyboardInterrupt):
    """A run stopped by Ctrl-C or SIGTERM; its checkpoint is where to go on from."""

    def __init__(self, steps: int, checkpoint: Path | None) -> None:
        where = (
            f"checkpoint at {checkpoint}; continue with --resume --trust-pickles"
            if checkpoint is not None
            else "no checkpoint yet; start again"
        )
        super().__init__(f"interrupted at step {steps}; {where}")
        self.steps, self.checkpoint = steps, checkpoint


class StopSignals:
    """SIGTERM and SIGINT raise ``KeyboardInterrupt``, but never inside ``hold()``.

    A signal that comes while a checkpoint is being written is kept and
    raised once the write is done, so a stop never leaves half a checkpoint
    or a second traceback.
    """

    def __init__(self) -> None:
        self.holding = False
        self.pending = False

    def handle(self, signum: int, frame: Any) -> None:
        """The signal handler: stop now, or once the ``hold()`` block ends."""
        if self.holding:
            self.pending = True
            return
        raise KeyboardInterrupt

    @contextlib.contextmanager
    def installed(self) -> Iterator[StopSignals]:
        """Install the handlers for the block (in the main thread only)."""
        if threading.current_thread() is not threading.main_thread():
            yield self
            return
        previous = {
            sig: signal.signal(sig, self.handle)
            for sig in (signal.SIGTERM, signal.SIGINT)
        }
        try:
            yield self
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)

    @contextlib.contextmanager
    def hold(self) -> Iterator[None]:
        """No stop inside the block; one that came meanwhile is raised after it."""
        self.holding = True
        try:
            yield
        finally:
            self.holding = False
        if self.pending:
            self.pending = False
            raise KeyboardInterrupt


def _prepare_out(out: Path, checkpoints: Path, resume: bool, overwrite: bool) -> None:
    """Refuse to start over a run's files unless ``overwrite`` (or resuming)."""
    old = [out / name for name in OUTPUTS if (out / name).exists()]
    if checkpoints.is_dir() and any(
        p.name != RUN_FILE for p in checkpoints.iterdir()
    ):  # a run.json alone: a run killed before it saved anything
        old.append(checkpoints)
    if not resume:
        clear_earlier_run(out, old, overwrite, resumable=True)


def train(
    scenario: str = "random",
    timesteps: int = 1_000_000,
    out: str | Path = "runs/ppo",
    *,
    seed: int = 0,
    config: str | Path | None = None,
    resume: bool = False,
    trust_pickles: bool = False,
    overwrite: bool = False,
    progress: bool = True,
    kind: str | None = None,
    scenario_options: dict[str, Any] | None = None,
    command: str | None = None,
    log: Any = None,
) -> TrainResult:
    """Train PPO followers and write a trained agent to ``out``.

    Args:
        scenario: The training scenario (``paper`` is held out by convention).
        timesteps: Total env steps (agent-slot steps) of the run.
        out: Output directory: ``policy.safetensors`` and ``policy.json`` (the
            agent), ``model.zip`` (for training on), ``train.json``,
            ``checkpoints/``, ``tensorboard/``. It must be absent, empty or
            an earlier run's folder
            (``formation_env.agents.checkpoints.training_folder``).
        seed: Seeds PPO and the envs.
        config: A hyperparameter YAML file (default ``agents/config/SCENARIO.yaml``).
        resume: Carry on from the newest checkpoint in ``out`` that loads;
            the set-up must be the checkpoints' (``checkpoints/run.json``).
            Checkpoints are pickles (code runs when they load): ``resume``
            needs ``trust_pickles``.
        trust_pickles: Let ``resume`` load the checkpoints (``--trust-pickles``):
            only for a run one made oneself.
        overwrite: Start over, deleting an earlier run's files in ``out``.
        progress: Show a progress bar.
        kind: Override the config's ``kind`` (``ppo`` or ``ppo-residual``).
        scenario_options: Env and scenario options (``--option``), over the
            config's ``scenario_options``.
        command: The command line to record in ``train.json``.
        log: Called with a line for what a resume skipped (default: stderr).

    Raises:
        FileExistsError: ``out`` holds a run (without ``resume``/``overwrite``).
        formation_env.storage.output_folder.OutputRefused: ``out`` is not a training
            run's folder, or another command holds its lock.
        FileNotFoundError: ``resume`` and no checkpoint loads.
        ValueError: a bad config, ``resume`` without ``trust_pickles``, or
            ``resume`` with another set-up.
        TrainingInterrupted: Ctrl-C or SIGTERM (the last checkpoint stays).
    """
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecMonitor

    check_timesteps(timesteps)
    if resume and overwrite:
        raise ValueError("--resume carries a run on, --overwrite starts over: not both")
    if resume and not trust_pickles:
        raise ValueError(RESUME_NEEDS_TRUST)
    say = log or (lambda line: print(line, file=sys.stderr))
    cfg = TrainConfig.from_yaml(config_for(scenario, config), kind=kind)
    extra = dict(scenario_options or {})
    setup = {
        "scenario": scenario,
        "seed": seed,
        "options": {
            k: list(v) if isinstance(v, tuple) else v for k, v in extra.items()
        },
        "config": _config_record(cfg, ignore=("checkpoint_every", "prefetch")),
    }
    out = Path(out)
    checkpoints = out / "checkpoints"
    record_command = recorded_command(command)
    with training_folder(out, scenario, config):
        for folder in (out, checkpoints):
            remove_stale_temporaries(folder)
        previous = RunRecord.read(checkpoints) if resume else None
        if resume:
            if not candidates(checkpoints)[0]:
                if previous is None:
                    raise FileNotFoundError(f"--resume: no checkpoint in {checkpoints}")
                # killed before its first checkpoint: the run starts from step 0
                resume = False
            if previous is not None:
                differ = previous.mismatch(setup)
                if differ:
                    raise ValueError(
                        f"--resume with another set-up than {checkpoints / RUN_FILE}: "
                        + "; ".join(differ)
                        + ". Resume with the run's own arguments, or train into "
                        "another --out"
                    )
        _prepare_out(out, checkpoints, resume, overwrite)
        torch.set_num_threads(1)
        monitor = VecMonitor(make_vec_env(scenario, cfg, seed, extra))
        try:
            return _run(
                PPO,
                BaseCallback,
                monitor,
                cfg,
                setup,
                previous,
                out,
                checkpoints,
                timesteps,
                seed,
                resume,
                progress,
                record_command,
                say,
            )
        finally:
            monitor.close()


def _config_record(cfg: TrainConfig, ignore: tuple[str, ...] = ()) -> dict[str, Any]:
    """The recipe as JSON; ``history`` only when it is not 0 (as runs before it)."""
    if not cfg.history:
        ignore = ignore + ("history",)
    return {
        k: list(v) if isinstance(v, tuple) else v
        for k, v in asdict(cfg).items()
        if k not in ignore
    }


def _run(
    PPO: Any,
    BaseCallback: Any,
    monitor: Any,
    cfg: TrainConfig,
    setup: dict[str, Any],
    previous: RunRecord | None,
    out: Path,
    checkpoints: Path,
    timesteps: int,
    seed: int,
    resume: bool,
    progress: bool,
    command: str,
    say: Any,
) -> TrainResult:
    """The run itself, the output directory locked and checked."""
    if resume:
        model, venv, done, stem, notes = load_checkpoint(checkpoints, monitor, PPO)
        for note in notes:
            say(f"resume: {note}")
        say(f"resume: from {stem} (step {done})")
    else:
        done = 0
        venv, model = new_model(monitor, cfg, seed, str(out / "tensorboard"))
    commands = (previous.commands if previous is not None else []) + [
        {"command": command, "from_step": done}
    ]
    RunRecord(setup, commands).write(checkpoints)

    class Checkpoints(BaseCallback):
        """Save at a rollout's start, once ``checkpoint_every`` steps have passed."""

        def __init__(self) -> None:
            super().__init__()
            self.last = done

        def _on_rollout_start(self) -> None:
            log_std = log_std_at(cfg, int(self.model.num_timesteps), done + remaining)
            if log_std is not None:
                parameter = self.model.policy.log_std
                parameter.requires_grad_(False)
                parameter.data.fill_(log_std)
            if self.model.num_timesteps - self.last >= cfg.checkpoint_every:
                with stops.hold():
                    save_checkpoint(self.model, venv, checkpoints)
                self.last = self.model.num_timesteps

        def _on_step(self) -> bool:
            return True

    start = time.perf_counter()
    # PPO trains whole rollouts (n_steps per slot): the budget is rounded up to
    # them, as PPO would overshoot to, so the progress bar ends at its total.
    rollout = cfg.n_steps * int(venv.num_envs)
    remaining = -(-(timesteps - done) // rollout) * rollout
    stops = StopSignals()
    try:
        with stops.installed():
            if remaining > 0:
                model.learn(
                    total_timesteps=remaining,
                    callback=Checkpoints(),
                    reset_num_timesteps=not resume,
                    progress_bar=progress,
                    tb_log_name="ppo",
                )
            seconds = time.perf_counter() - start
            with stops.hold():
                if int(model.num_timesteps) != done or not resume:
                    save_checkpoint(model, venv, checkpoints)
                return _write_agent(
                    model,
                    venv,
                    cfg,
                    setup,
                    commands,
                    out,
                    timesteps,
                    seed,
                    done,
                    seconds,
                    checkpoints,
                )
    except KeyboardInterrupt:
        found = latest_checkpoint(checkpoints)
        raise TrainingInterrupted(
            int(model.num_timesteps), found[1] if found else None
        ) from None


def _write_agent(
    model: Any,
    venv: Any,
    cfg: TrainConfig,
    setup: dict[str, Any],
    commands: list[dict[str, Any]],
    out: Path,
    timesteps: int,
    seed: int,
    done: int,
    seconds: float,
    checkpoints: Path,
) -> TrainResult:
    """Write the trained agent's files and ``train.json`` (the run is complete)."""
    steps = int(model.num_timesteps)
    commands[-1].update(to_step=steps, seconds=round(seconds, 1))
    RunRecord(setup, commands).write(checkpoints)
    with atomic_path(out / MODEL_FILE) as tmp:
        model.save(tmp)
    ActorNetwork.from_sb3(model).save(out / ACTOR_FILE)
    stats = venv.obs_rms
    mean = np.array(stats.mean, dtype=np.float64)
    if cfg.zero_error_feedback:  # UncentredErrorNormalize: not subtracted
        from .feedback import uncentred_mean

        mean = uncentred_mean(mean, cfg.history)
    save_head(
        out,
        head_of(
            cfg,
            obs_mean=tuple(float(x) for x in mean),
            obs_var=tuple(float(x) for x in stats.var),
            clip_obs=float(venv.clip_obs),
            epsilon=float(venv.epsilon),
        ),
    )
    record = {
        "command": commands[0]["command"],
        "scenario": setup["scenario"],
        "seed": seed,
        "timesteps": steps,
        "requested_timesteps": timesteps,
        "train_seconds_this_run": round(seconds, 1),
        "options": setup["options"],
        "config": _config_record(cfg),
        "commands": commands,
    }
    atomic_write_text(out / "train.json", json.dumps(record, indent=2))
    return TrainResult(
        out=out, timesteps=steps, seconds=seconds, steps_this_run=steps - done
    )
