"""Loading agents runs nothing from their files; shipped names mean shipped agents."""

from __future__ import annotations

import base64
import builtins
import io
import json
import pickle
import shutil
import zipfile

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from formation_env.agents import load_policy  # noqa: E402
from formation_env.agents.network import ACTOR_FILE, ActorNetwork  # noqa: E402
from formation_env.agents.policy import MODELS_DIR, resolve_model_dir  # noqa: E402
from formation_env.evaluation import resolve_policy  # noqa: E402


class Payload:
    """Unpickling this creates ``marker``: what an attacker's code would do."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (builtins.open, (self.marker, "w"))


def poisoned_zip(source, target, marker, *, entry="clip_range", in_pth=False):
    """A copy of the model.zip ``source`` whose ``data[entry]`` (or policy.pth) is
    a pickle that creates ``marker`` when loaded."""
    with zipfile.ZipFile(source) as archive:
        members = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(members["data"])
    data[entry] = {
        ":type:": "<class 'Payload'>",
        ":serialized:": base64.b64encode(pickle.dumps(Payload(marker))).decode(),
    }
    members["data"] = json.dumps(data).encode()
    if in_pth:
        import torch

        buffer = io.BytesIO()
        torch.save({"action_net.weight": Payload(marker)}, buffer)
        members["policy.pth"] = buffer.getvalue()
    with zipfile.ZipFile(target, "w") as archive:
        for name, content in members.items():
            archive.writestr(name, content)


def agent_copy(tmp_path, name="ppo", *, actor=True):
    directory = tmp_path / f"agent-{name}"
    directory.mkdir()
    shutil.copy(MODELS_DIR / name / "policy.json", directory)
    if actor:
        shutil.copy(MODELS_DIR / name / ACTOR_FILE, directory)
    return directory


OBS = np.array([[0.1, -0.2, 0.3, 0.3, 0.0], [2.0, 1.0, -3.0, 0.5, 0.4]])


def test_a_poisoned_model_zip_runs_nothing_and_the_agent_acts_as_shipped(tmp_path):
    marker = tmp_path / "pwned"
    directory = agent_copy(tmp_path)
    poisoned_zip(MODELS_DIR / "ppo" / "model.zip", directory / "model.zip", marker)
    policy = load_policy(directory)
    np.testing.assert_array_equal(policy.act(OBS), load_policy("ppo").act(OBS))
    assert not marker.exists()
    # the same through the CLI's resolver and a short evaluation
    resolved = resolve_policy(str(directory))
    resolved.act(OBS)
    assert not marker.exists()


def test_an_agent_without_safetensors_is_read_from_tensors_only(tmp_path):
    marker = tmp_path / "pwned"
    directory = agent_copy(tmp_path, actor=False)
    poisoned_zip(MODELS_DIR / "ppo" / "model.zip", directory / "model.zip", marker)
    np.testing.assert_array_equal(
        load_policy(directory).act(OBS), load_policy("ppo").act(OBS)
    )
    assert not marker.exists()
    # a pickled object in policy.pth is refused, not run
    poisoned_zip(
        MODELS_DIR / "ppo" / "model.zip", directory / "model.zip", marker, in_pth=True
    )
    with pytest.raises(ValueError, match="policy.pth holds more than tensors"):
        load_policy(directory)
    assert not marker.exists()


def test_the_shipped_actor_file_holds_the_model_zip_network(tmp_path):
    from stable_baselines3 import PPO

    obs = np.random.default_rng(0).normal(size=(500, 5)).astype(np.float32) * 3
    for name in ("ppo", "ppo-residual"):
        model = PPO.load(MODELS_DIR / name / "model.zip", device="cpu")  # ours
        expected, _ = model.policy.predict(obs, deterministic=True)
        actor = ActorNetwork.load(MODELS_DIR / name / ACTOR_FILE)
        baseline = None
        if load_policy(name).head.zero_error:  # the error entries zeroed
            baseline = obs.copy()
            baseline[:, :3] = 0.0
        np.testing.assert_array_equal(actor(obs, baseline), expected)


def test_a_corrupt_actor_file_is_named(tmp_path):
    directory = agent_copy(tmp_path, actor=False)
    (directory / ACTOR_FILE).write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{bad")
    with pytest.raises(ValueError, match=ACTOR_FILE):
        load_policy(directory)


def test_an_rllib_checkpoint_is_not_unpickled_without_trust(tmp_path):
    (tmp_path / "rllib_checkpoint.json").write_text("{}")
    with pytest.raises(ValueError, match="trust_pickles=True"):
        load_policy(tmp_path)


def test_a_local_folder_does_not_shadow_a_shipped_agent(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    local = tmp_path / "ppo"
    local.mkdir()
    for file in ("policy.json", ACTOR_FILE):
        shutil.copy(MODELS_DIR / "ppo-residual" / file, local)
    assert resolve_model_dir("ppo") == MODELS_DIR / "ppo"
    assert load_policy("ppo").head.kind == "ppo"
    # the folder is reached by a path
    assert resolve_model_dir("./ppo") == local.relative_to(tmp_path)
    assert load_policy("./ppo").head.kind == "ppo-residual"
    assert resolve_policy("ppo").head.kind == "ppo"
