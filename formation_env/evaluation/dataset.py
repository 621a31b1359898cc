"""Minari datasets of a follower: ``Follower-v0``'s episodes under a policy.

``collect_episodes`` runs ``formation_env/Follower-v0`` (``FollowerEnv``, made
with ``gymnasium.make``) on one scenario and a list of seeds, the learner
driven by a policy (any ``--policy`` spec, or ``OPTIMUM``: the learner's
optimal inputs, the first stage of the episode optimum ``J*``,
``formation_env.evaluation.optimum``)
and every other robot by the env's default, the RH-LF law (14)/(23). Each
step keeps what the env was given and gave back: the observation, the
action, the reward ``-L(e) dt`` (13), the termination and truncation.

The action recorded is the one stepped: the policy's action as float32 (the
action space's dtype), clipped to the space's box, so replaying the
recorded actions in ``dataset.recover_environment()`` reset with the
recorded seed gives the recorded rewards bit for bit (on one machine and
one set of library versions).

``write_dataset`` writes them as a Minari dataset (Farama's format for
offline RL; the ``dataset`` extra) under Minari's data path
(``MINARI_DATASETS_PATH``, else ``~/.minari/datasets``), with the env's spec
(``dataset.recover_environment()``), the seed of every episode (its
``seed`` attribute) and what made it (``metadata["formation_env"]``). The
folder follows the rule of every ``formation`` command
(``formation_env.storage.output_folder``): a new id is written whole
(staged, then renamed into place); an existing one is replaced only when
asked (``overwrite``) and only if this command wrote it.
"""

from __future__ import annotations

import importlib.metadata
import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np

from ..actions import robot_row
from ..extras import require
from ..follower import ENV_ID
from ..policy import check_actions
from ..storage.output_folder import (
    MARKER,
    OutputRefused,
    output_state,
    read_marker,
    shown,
    staged_output,
)
from .rollout import policy_name

DATASET_COMMAND = "formation dataset"
"""The command that marks the datasets it writes (``output_folder.MARKER``)."""

OPTIMUM = "optimum"
"""The ``--policy`` of the episode optimum's inputs (not a policy: an input
sequence solved for each seed, ``formation_env.evaluation.optimum``)."""

METADATA_KEY = "formation_env"
"""The dataset metadata entry saying what made the dataset."""

DATA_FORMAT = "hdf5"
"""Minari's storage format written (its default; h5py)."""

Actor = Callable[[int, np.ndarray], Any]
"""The learner's action at step ``t`` for its observation: ``(t, obs (5,))``."""


@dataclass(frozen=True)
class RecordedEpisode:
    """One episode of the learner, as Minari stores it.

    Attributes:
        seed: The reset seed.
        observations: ``(T + 1, 5)`` float32, from the reset's on.
        actions: ``(T, 2)`` float32, the actions stepped.
        rewards: ``(T,)`` float64.
        terminations: ``(T,)`` bool.
        truncations: ``(T,)`` bool.
    """

    seed: int
    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminations: np.ndarray
    truncations: np.ndarray

    @property
    def cost(self) -> float:
        """The learner's ``J``: minus the return (9) with ``R = 0``."""
        return -float(np.sum(self.rewards))


def make_follower_env(
    scenario: str, options: Mapping[str, Any], learner: str | None = None
) -> gymnasium.Env[Any, Any]:
    """``gymnasium.make("formation_env/Follower-v0", ...)``, its spec JSON-safe.

    The options go through JSON first (a tuple becomes a list), so the env is
    made with exactly the arguments its recorded spec will make again.

    Raises:
        ValueError: an option is not JSON (the spec could not be recorded),
            ``normalize_actions`` is set (the dataset's actions are physical),
            or the env refuses the options.
    """
    if options.get("normalize_actions"):
        raise ValueError(
            "normalize_actions=True is not recorded: the dataset's actions are "
            "in physical units (v, omega); normalize them in your learner"
        )
    if "others" in options:
        raise ValueError(
            "others is not an option here: the other robots run Follower-v0's "
            "default, the RH-LF law, so that the recorded env spec makes them again"
        )
    kwargs: dict[str, Any] = {"scenario": scenario, **options}
    if learner is not None:
        kwargs["learner"] = learner
    try:
        plain = json.loads(json.dumps(kwargs))
    except (TypeError, ValueError) as error:
        raise ValueError(
            f"the env's options must be JSON values to be recorded: {error}"
        ) from None
    return gymnasium.make(ENV_ID, **plain)


def _learner_of(env: gymnasium.Env[Any, Any]) -> Any:
    """The ``FollowerEnv`` under the wrappers of ``gymnasium.make``."""
    return env.unwrapped


def policy_actor(policy: Any) -> Callable[[int, Any], Actor]:
    """The actor of a policy object: its ``act`` on ``(1, 5)``, reset per episode."""
    name = policy_name(policy)

    def start(seed: int, env: Any) -> Actor:
        reset = getattr(policy, "reset", None)
        if callable(reset):
            reset()

        def act(step: int, observation: np.ndarray) -> Any:
            obs = np.asarray(observation, dtype=np.float64)[None]
            return check_actions(policy.act(obs), 1, name)[0]

        return act

    return start


def optimum_actor(
    scenario: str,
    options: Mapping[str, Any],
    progress: Callable[[str], None] | None = None,
) -> Callable[[int, Any], Actor]:
    """The actor replaying the learner's optimal inputs, solved for each seed.

    The learner's own optimum: the graph-order stage of ``J*``
    (``optimum.episode_optimum`` without the joint refinement, where a
    follower may pay more so that the one it leads pays less), which for a
    follower led by ``R_1`` alone is the exact minimum of its ``J`` given
    the leader's motion, a bound on its ``J`` under any policy. The learner
    must be led by ``R_1`` alone: the other followers run the RH-LF law
    here, not their optimal inputs.

    Raises:
        ValueError: (when an episode starts) the learner follows a follower.
    """
    from .optimum import episode_optimum

    def start(seed: int, env: Any) -> Actor:
        follower = _learner_of(env)
        formation = follower.formation
        robot = int(formation.possible_agents.index(follower.learner))
        row = robot_row(follower.learner)
        leaders = formation.scenario.graph.leaders[row]
        if any(i != 0 for i in leaders):
            raise ValueError(
                f"the optimum's inputs of {follower.learner} assume its leaders "
                f"(R{', R'.join(str(i + 1) for i in leaders)}) on their optimal "
                "inputs, but the other robots run the RH-LF law here: choose a "
                "learner led by R1 alone (robot_2)"
            )
        result = episode_optimum(
            scenario, seed, options, smoothing=(), progress=progress
        )
        column = np.asarray(result.actions[:, robot], dtype=np.float64)

        def act(step: int, observation: np.ndarray) -> Any:
            return column[step]

        return act

    return start


def record_episode(
    env: gymnasium.Env[Any, Any], start: Callable[[int, Any], Actor], seed: int
) -> RecordedEpisode:
    """One episode from ``reset(seed=seed)`` to its end, every step kept.

    The action stepped is the actor's, as float32 clipped to the action
    space (what is recorded is exactly what the env was given).
    """
    observation, _ = env.reset(seed=seed)
    act = start(seed, env)
    space = env.action_space
    assert isinstance(space, gymnasium.spaces.Box)
    low, high = space.low, space.high
    observations = [observation]
    actions: list[np.ndarray] = []
    rewards: list[float] = []
    terminations: list[bool] = []
    truncations: list[bool] = []
    ended = False
    while not ended:
        raw = np.asarray(act(len(actions), observation), dtype=np.float64)
        action = np.clip(raw.astype(np.float32), low, high)
        observation, reward, terminated, truncated, _ = env.step(action)
        observations.append(observation)
        actions.append(action)
        rewards.append(float(reward))
        terminations.append(bool(terminated))
        truncations.append(bool(truncated))
        ended = bool(terminated or truncated)
    return RecordedEpisode(
        seed=seed,
        observations=np.stack(observations).astype(np.float32),
        actions=np.stack(actions),
        rewards=np.array(rewards, dtype=np.float64),
        terminations=np.array(terminations, dtype=bool),
        truncations=np.array(truncations, dtype=bool),
    )


def collect_episodes(
    env: gymnasium.Env[Any, Any],
    start: Callable[[int, Any], Actor],
    seeds: Sequence[int],
    report: Callable[[RecordedEpisode], None] | None = None,
) -> list[RecordedEpisode]:
    """``record_episode`` for every seed, in order (``report`` after each)."""
    episodes = []
    for seed in seeds:
        episode = record_episode(env, start, int(seed))
        episodes.append(episode)
        if report is not None:
            report(episode)
    return episodes


# ------------------------------------------------------------------ writing


def require_minari() -> None:
    """Raise an ``ImportError`` naming the ``dataset`` extra without Minari."""
    # minari 0.5.4's HDF5 storage imports PIL, which its hdf5 extra does not bring
    require(
        "dataset", "minari", "h5py", "PIL", what="formation dataset (Minari datasets)"
    )


def check_dataset_id(dataset_id: str) -> None:
    """Refuse an id Minari cannot parse: ``(namespace/)name(-vN)``.

    Raises:
        ValueError: saying what an id looks like.
    """
    from minari.dataset.minari_dataset import parse_dataset_id

    if not dataset_id.rpartition("-v")[2].isdigit():
        raise ValueError(
            f"--id {dataset_id!r} has no version: end it with -vN, e.g. {dataset_id}-v0"
        )
    try:
        parse_dataset_id(dataset_id)
    except (ValueError, TypeError):
        raise ValueError(
            f"--id {dataset_id!r} is not a Minari dataset id: "
            "(namespace/)name-vN, letters, digits, '_' and '-', e.g. "
            "formation_env/paper/rhlf-rh-v0"
        ) from None


def dataset_path(dataset_id: str) -> Path:
    """The folder of ``dataset_id`` under Minari's data path."""
    from minari.storage import get_dataset_path

    return Path(get_dataset_path(dataset_id))


def check_dataset_target(dataset_id: str, overwrite: bool) -> Path:
    """The folder to write ``dataset_id`` into, or a refusal that says what to do.

    An absent (or empty) folder is written; one this command wrote is
    replaced with ``overwrite`` only, and only if nothing was added to it
    since; anything else (another tool's dataset, files of yours) is
    refused and never removed.

    Raises:
        OutputRefused: as above.
    """
    path = dataset_path(dataset_id)
    label = f"dataset {dataset_id} ({shown(path)})"
    if path.is_symlink() or (path.exists() and not path.is_dir()):
        raise OutputRefused(f"{label} is not a folder; give another --id")
    if not path.exists() or not any(path.iterdir()):
        return path
    marker = read_marker(path)
    if marker is None or marker["command"] != DATASET_COMMAND:
        raise OutputRefused(
            f"{label} exists and was not written by {DATASET_COMMAND}; it is "
            "never replaced: give another --id (or a new version, -vN)"
        )
    if not overwrite:
        raise OutputRefused(
            f"{label} exists (an earlier {DATASET_COMMAND}); pass --overwrite to "
            "replace it, or give another --id (a new version, -vN)"
        )
    output_state(path, DATASET_COMMAND, label)  # no file added to it since
    return path


def write_dataset(
    dataset_id: str,
    episodes: Sequence[RecordedEpisode],
    env: gymnasium.Env[Any, Any],
    metadata: Mapping[str, Any],
    *,
    overwrite: bool = False,
) -> Path:
    """Write ``episodes`` as the Minari dataset ``dataset_id``; its folder.

    The dataset records ``env``'s spec (``recover_environment``), its
    spaces, each episode's seed and Minari's per-episode reward statistics
    (``rewards_sum``: minus the learner's ``J``), and ``metadata`` (Minari's
    keys, e.g. ``algorithm_name``, ``description``, and
    ``metadata["formation_env"]``).

    Raises:
        OutputRefused: the id exists and may not be replaced
            (``check_dataset_target``).
        ImportError: without Minari (the ``dataset`` extra).
    """
    require_minari()
    from minari import EpisodeMetadataCallback
    from minari.data_collector.episode_buffer import EpisodeBuffer
    from minari.dataset.minari_storage import MinariStorage
    from minari.namespace import create_namespace, list_local_namespaces

    check_dataset_id(dataset_id)
    target = check_dataset_target(dataset_id, overwrite)
    record = {
        "dataset_id": dataset_id,
        "minari_version": importlib.metadata.version("minari"),
        **metadata,
    }
    with staged_output(target, DATASET_COMMAND) as stage:
        storage = MinariStorage.new(
            stage / "data",
            observation_space=env.observation_space,
            action_space=env.action_space,
            env_spec=env.spec,
            data_format=DATA_FORMAT,
        )
        storage.update_metadata(record)
        storage.update_episodes(
            [
                EpisodeBuffer(
                    id=i,
                    seed=e.seed,
                    observations=e.observations,
                    actions=e.actions,
                    rewards=e.rewards.tolist(),
                    terminations=e.terminations.tolist(),
                    truncations=e.truncations.tolist(),
                    infos={},
                )
                for i, e in enumerate(episodes)
            ]
        )
        storage.update_episode_metadata(storage.apply(EpisodeMetadataCallback()))
    namespace = dataset_id.rpartition("/")[0]
    if namespace and namespace not in list_local_namespaces():
        create_namespace(namespace)
    return target


def dataset_files(path: Path) -> list[Path]:
    """The files of a written dataset (its marker aside), for the command's output."""
    return sorted(p for p in path.rglob("*") if p.is_file() and p.name != MARKER)
