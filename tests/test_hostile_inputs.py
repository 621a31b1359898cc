"""Hostile or malformed input files and loaders: each ends at once with one line.

One test per defect: code run from a file (a pickled checkpoint), a read
that hangs or grows without bound (YAML aliases, FIFOs, ``/dev/zero``, an
ONNX ``Loop``, a zip bomb, a huge name or recipe), a traceback where one
line belongs (huge integers, deep nesting, onnxruntime errors, unhashable
keys, a huge ``--option``, ``--policy os:system``) and a wrong result taken
silently (ONNX outputs of another shape, weights of another dtype, a key
given twice). The ones that hung or grew before run ``formation`` in a
subprocess with a timeout and a memory limit.
"""

from __future__ import annotations

import builtins
import json
import os
import pickle
import resource
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

import formation_env as fe
from formation_env import cli
from formation_env.evaluation import resolve_policy

pytest.importorskip("stable_baselines3")

from formation_env.agents import load_policy  # noqa: E402
from formation_env.agents.network import ACTOR_FILE  # noqa: E402
from formation_env.agents.policy import MODELS_DIR  # noqa: E402

SCENARIO = (
    "robots: 3\n"
    "path: {speed: 0.3, segments: [{straight: {duration: 20.0}}]}\n"
    "shapes: {line: {family: collateral, spacing: 1.0}}\n"
)
"""A valid scenario file; the cases add or change one key."""

TINY_CONFIG = "num_formations: 4\nn_steps: 32\nbatch_size: 64\nn_epochs: 1\n"

TIMEOUT = 60
"""Seconds a subprocess may take (it ends in a few; it hung before the fix)."""


def alias_bomb(key: str) -> str:
    """``key: [...]``: 9 levels of 9 aliases each, 9**10 strings once expanded."""
    names = "abcdefghij"
    parts = ['&a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for previous, name in zip(names, names[1:], strict=False):
        parts.append(f"&{name} [" + ", ".join([f"*{previous}"] * 9) + "]")
    return f"{key}: [" + ", ".join(parts) + "]\n"


def _memory_limit() -> None:
    limit = 3 << 30  # a read without end fails here, not on the machine
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))


def formation(*args: str) -> subprocess.CompletedProcess[str]:
    """``formation ARGS`` in a subprocess, bounded in time and memory."""
    return subprocess.run(
        [sys.executable, "-m", "formation_env.cli", *args],
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
        preexec_fn=_memory_limit,
    )


def usage_error(stderr: str, *fragments: str) -> str:
    """The one error line of a usage error (exit 2), checked for ``fragments``."""
    assert "Traceback" not in stderr, stderr
    errors = [line for line in stderr.splitlines() if ": error: " in line]
    assert len(errors) == 1, stderr
    assert stderr.rstrip().endswith(errors[0]), stderr
    for fragment in fragments:
        assert fragment in errors[0], errors[0]
    return errors[0]


def check_error(output: str, *fragments: str) -> str:
    """The one line ``formation scenario check`` prints for a bad file (stdout)."""
    assert "Traceback" not in output, output
    lines = output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("formation scenario check: ")
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    return lines[0]


def cli_error(capsys: pytest.CaptureFixture[str], argv: list[str], *fragments: str):
    """Run ``formation ARGV`` in-process: a usage error naming ``fragments``."""
    with pytest.raises(SystemExit) as exit_info:
        cli.main(argv)
    assert exit_info.value.code == 2
    return usage_error(capsys.readouterr().err, *fragments)


def agent_copy(tmp_path: Path, name: str = "ppo") -> Path:
    directory = tmp_path / f"agent-{name}"
    directory.mkdir()
    for file in ("policy.json", ACTOR_FILE):
        shutil.copy(MODELS_DIR / name / file, directory)
    return directory


# --------------------------------------------------------- 3. code from files


class Payload:
    """Unpickling this creates ``marker``: what an attacker's code would do."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (builtins.open, (self.marker, "w"))


def test_resume_unpickles_no_checkpoint_without_trust_pickles(tmp_path, capsys):
    out, marker = tmp_path / "run", tmp_path / "pwned"
    checkpoints = out / "checkpoints"
    checkpoints.mkdir(parents=True)
    stem = checkpoints / "step_0000000256"
    for suffix in (".zip", ".pkl", ".state.pkl"):
        Path(f"{stem}{suffix}").write_bytes(pickle.dumps(Payload(marker)))
    (checkpoints / "latest.json").write_text(
        json.dumps({"steps": 256, "stem": stem.name})
    )
    config = tmp_path / "tiny.yaml"
    config.write_text(TINY_CONFIG)
    argv = ["train", "--timesteps", "512", "--out", str(out), "--config", str(config)]
    cli_error(capsys, [*argv, "--resume"], "--trust-pickles", "pickles")
    assert not marker.exists()
    assert sorted(p.name for p in checkpoints.iterdir()) == [
        "latest.json",
        "step_0000000256.pkl",
        "step_0000000256.state.pkl",
        "step_0000000256.zip",
    ]


# ----------------------------------------------- 4. hangs and unbounded memory


def test_a_yaml_alias_bomb_is_refused_at_once(tmp_path):
    scenario = tmp_path / "bomb.yaml"
    scenario.write_text(SCENARIO + alias_bomb("name"))
    config = tmp_path / "config.yaml"
    config.write_text(alias_bomb("net_arch"))
    assert len(scenario.read_bytes()) < 1000 and len(config.read_bytes()) < 600
    checked = formation("scenario", "check", str(scenario))
    assert checked.returncode == 2 and "Traceback" not in checked.stderr
    check_error(checked.stdout, "line 4", "anchors (&a) are not allowed")
    trained = formation(
        "train",
        "--timesteps",
        "64",
        "--out",
        str(tmp_path / "r"),
        "--config",
        str(config),
    )
    assert trained.returncode == 2
    usage_error(trained.stderr, "config.yaml, line 1", "anchors (&a) are not allowed")
    assert not (tmp_path / "r").exists()


def test_policy_json_as_a_fifo_or_a_link_to_dev_zero_is_refused_at_once(tmp_path):
    fifo = agent_copy(tmp_path, "ppo")
    (fifo / "policy.json").unlink()
    os.mkfifo(fifo / "policy.json")
    zero = tmp_path / "zero"
    shutil.copytree(fifo, zero, ignore=shutil.ignore_patterns("policy.json"))
    (zero / "policy.json").symlink_to("/dev/zero")
    for agent, kind in ((fifo, "a FIFO"), (zero, "a character device")):
        done = formation(
            "evaluate",
            "--policy",
            str(agent),
            "--seeds",
            "1",
            "--out",
            str(tmp_path / "e"),
        )
        assert done.returncode == 2
        usage_error(done.stderr, f"{agent / 'policy.json'} is {kind}, not a regular")


def test_a_scenario_file_that_is_a_fifo_is_refused_at_once(tmp_path):
    fifo = tmp_path / "scenario.yaml"
    os.mkfifo(fifo)
    code = (
        "import formation_env as fe\n"
        f"try:\n    fe.parallel_env(scenario={str(fifo)!r})\n"
        "except ValueError as error:\n    print(error)\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=TIMEOUT
    )
    assert done.stdout.strip() == (
        f"the scenario file {fifo} is a FIFO, not a regular file: only regular "
        "files are read"
    )


def _onnx_policy(path: Path, nodes, initializers=(), output_shape=("N", 2)) -> Path:
    """An ONNX file: ``observation (N, 5)`` through ``nodes`` to ``action``."""
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    from onnx import TensorProto, helper

    graph = helper.make_graph(
        nodes,
        "hostile",
        [helper.make_tensor_value_info("observation", TensorProto.FLOAT, ["N", 5])],
        [
            helper.make_tensor_value_info(
                "action", TensorProto.FLOAT, list(output_shape)
            )
        ],
        list(initializers),
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 9
    path.write_bytes(model.SerializeToString())
    return path


def _first_two_columns(output: str = "action"):
    """Nodes and initializers taking ``(N, 5)`` to its first two columns ``(N, 2)``."""
    from onnx import helper, numpy_helper

    pick = numpy_helper.from_array(np.eye(5, 2, dtype=np.float32), name="pick")
    return [helper.make_node("MatMul", ["observation", "pick"], [output])], [pick]


def test_an_onnx_loop_of_2_62_steps_is_refused_at_load(tmp_path):
    pytest.importorskip("onnx")
    from onnx import TensorProto, helper, numpy_helper

    nodes, tensors = _first_two_columns("start")
    body = helper.make_graph(
        [
            helper.make_node("Identity", ["cond_in"], ["cond_out"]),
            helper.make_node("Identity", ["v_in"], ["v_out"]),
        ],
        "body",
        [
            helper.make_tensor_value_info("i", TensorProto.INT64, []),
            helper.make_tensor_value_info("cond_in", TensorProto.BOOL, []),
            helper.make_tensor_value_info("v_in", TensorProto.FLOAT, ["N", 2]),
        ],
        [
            helper.make_tensor_value_info("cond_out", TensorProto.BOOL, []),
            helper.make_tensor_value_info("v_out", TensorProto.FLOAT, ["N", 2]),
        ],
    )
    tensors += [
        numpy_helper.from_array(np.array(2**62, dtype=np.int64), name="trips"),
        numpy_helper.from_array(np.array(True), name="go"),
    ]
    nodes.append(
        helper.make_node("Loop", ["trips", "go", "start"], ["action"], body=body)
    )
    path = _onnx_policy(tmp_path / "loop.onnx", nodes, tensors)
    with pytest.raises(ValueError, match="the operator Loop is not allowed"):
        load_policy(str(path))


def test_a_zip_bomb_model_zip_is_refused_unread(tmp_path):
    directory = tmp_path / "agent"
    directory.mkdir()
    shutil.copy(MODELS_DIR / "ppo" / "policy.json", directory)
    with zipfile.ZipFile(
        directory / "model.zip", "w", zipfile.ZIP_DEFLATED, compresslevel=1
    ) as archive:  # 300 MiB of zeros in 1.4 MB
        with archive.open("data", "w", force_zip64=True) as member:
            for _ in range(300):
                member.write(bytes(1 << 20))
    assert (directory / "model.zip").stat().st_size < 2 << 20
    with pytest.raises(ValueError, match="would extract to 314,572,800 bytes, more"):
        load_policy(directory)


def test_a_long_scenario_name_is_refused(tmp_path, capsys):
    scenario = tmp_path / "long.yaml"
    scenario.write_text(SCENARIO + "name: " + "x" * 100_000 + "\n")
    assert cli.main(["scenario", "check", str(scenario)]) == 2
    line = check_error(capsys.readouterr().out, "line 4: name: must be a")
    assert "at most 80 printable characters" in line and len(line) < 400


def test_a_recipe_too_large_for_memory_is_refused(tmp_path):
    from formation_env.agents.training import TrainConfig

    config = tmp_path / "huge.yaml"
    config.write_text("n_steps: 1000000000\n")
    with pytest.raises(ValueError, match=r"n_steps \* num_formations must be at most"):
        TrainConfig.from_yaml(config)


# ------------------------------------------------ 5. one line, not a traceback

HUGE = "1" + "0" * 399


@pytest.mark.parametrize(
    ("name", "text", "read"),
    [
        ("scenario.yaml", SCENARIO.replace("speed: 0.3", f"speed: {HUGE}"), "scenario"),
        ("config.yaml", f"learning_rate: {HUGE}\n", "config"),
        ("policy.json", None, "agent"),
    ],
)
def test_integers_of_400_digits_are_refused_in_one_line(tmp_path, name, text, read):
    if read == "agent":
        path = agent_copy(tmp_path) / name
        head = json.loads(path.read_text())
        path.write_text(
            json.dumps(head).replace('"clip_obs": 10.0', f'"clip_obs": {HUGE}')
        )
    else:
        path = tmp_path / name
        path.write_text(text)
    with pytest.raises(
        ValueError, match="integers must be at most 9223372036854775807"
    ):
        _read(read, path)


def _read(kind: str, path: Path):
    from formation_env.agents.training import TrainConfig

    if kind == "scenario":
        return fe.load_scenario(path)
    if kind == "config":
        return TrainConfig.from_yaml(path)
    return load_policy(path.parent)


@pytest.mark.parametrize(
    ("name", "key", "read"),
    [("scenario.yaml", "start", "scenario"), ("config.yaml", "net_arch", "config")],
)
def test_450_levels_of_yaml_nesting_are_refused_in_one_line(tmp_path, name, key, read):
    path = tmp_path / name
    base = SCENARIO if read == "scenario" else ""
    path.write_text(base + f"{key}: " + "[" * 450 + "]" * 450 + "\n")
    with pytest.raises(ValueError, match="nested more than 32 deep"):
        _read(read, path)


def test_450_levels_of_json_nesting_are_refused_in_one_line(tmp_path):
    path = agent_copy(tmp_path) / "policy.json"
    head = json.loads(path.read_text())
    text = json.dumps(head).replace(
        '"clip_obs": 10.0', '"clip_obs": ' + "[" * 450 + "]" * 450
    )
    path.write_text(text)
    with pytest.raises(ValueError, match="nested more than 32 deep"):
        load_policy(path.parent)


def test_onnxruntime_errors_are_one_line(tmp_path, capsys):
    pytest.importorskip("onnx")
    from onnx import helper, numpy_helper

    # a reshape onnxruntime can do for 3 observations only, at run time
    nodes, tensors = _first_two_columns("columns")
    tensors.append(numpy_helper.from_array(np.array([3, 2]), name="three"))
    nodes.append(helper.make_node("Reshape", ["columns", "three"], ["action"]))
    path = _onnx_policy(tmp_path / "bad.onnx", nodes, tensors)
    out = tmp_path / "out"  # apart from the policy (an --out holding it is refused)
    argv = ["evaluate", "--policy", str(path), "--seeds", "1", "--out", str(out)]
    cli_error(capsys, argv, "onnxruntime failed on 1 observations")


def test_an_unhashable_config_key_is_refused_in_one_line(tmp_path):
    from formation_env.agents.training import TrainConfig

    path = tmp_path / "config.yaml"
    path.write_text("? [n_steps, n_epochs]\n: 1\n")
    with pytest.raises(ValueError, match=r"line 1: keys must be strings, got \["):
        TrainConfig.from_yaml(path)


@pytest.mark.parametrize(
    "value",
    ["-" * 100_000 + "1", "1+" * 50_000 + "1", "[" * 100_000],
    ids=["unary", "sum", "brackets"],
)
def test_a_100000_character_option_is_refused_in_one_line(capsys, value):
    line = cli_error(
        capsys, ["run", "--option", f"n_robots={value}"], "at most 4,096 characters"
    )
    assert len(line) < 300


def test_a_policy_spec_naming_os_system_is_refused_uncalled(
    tmp_path, capsys, monkeypatch
):
    calls = []

    def system(command):  # os.system's signature: the dict form, called per step
        calls.append(command)
        return 0

    monkeypatch.setattr(os, "system", system)
    argv = ["evaluate", "--policy", "os:system", "--seeds", "1", "--out", str(tmp_path)]
    cli_error(capsys, argv, "os is part of Python's standard library")
    assert calls == []
    # a name imported into a module from elsewhere is not called either
    module = tmp_path / "reexport.py"
    module.write_text("from shutil import rmtree\nfrom os import getpid\n")
    for name in ("rmtree", "getpid"):
        with pytest.raises(ValueError, match="not one defined in|built-in function"):
            resolve_policy(f"{module}:{name}")


# --------------------------------------------------- 6. wrong results accepted


@pytest.mark.parametrize("shape", ["2N x 1", "2 x N"])
def test_onnx_outputs_of_another_shape_are_refused(tmp_path, shape):
    pytest.importorskip("onnx")
    from onnx import helper, numpy_helper

    nodes, tensors = _first_two_columns("columns")
    if shape == "2N x 1":
        tensors.append(numpy_helper.from_array(np.array([-1, 1]), name="column"))
        nodes.append(helper.make_node("Reshape", ["columns", "column"], ["action"]))
    else:
        nodes.append(helper.make_node("Transpose", ["columns"], ["action"]))
    path = _onnx_policy(
        tmp_path / "shape.onnx", nodes, tensors, output_shape=("A", "B")
    )
    with pytest.raises(
        ValueError,
        match=r"must be float32 of shape \(N, 2\).*got float32 \(2, 1\) for N = 1",
    ):
        load_policy(str(path))


@pytest.mark.parametrize("kind", ["gain-schedule", "nmpc-distill"])
@pytest.mark.parametrize("dtype", [np.bool_, np.complex64, np.float16])
def test_numpy_agent_weights_of_another_dtype_are_refused(tmp_path, kind, dtype):
    from safetensors.numpy import load_file, save_file

    from formation_env.agents import load_policy

    directory = tmp_path / "agent"
    shutil.copytree(MODELS_DIR / kind, directory)
    weights = directory / "policy.safetensors"
    tensors = load_file(str(weights))
    tensors["layers.0.weight"] = tensors["layers.0.weight"].astype(dtype)
    save_file(tensors, str(weights))
    message = (
        f"not a valid {kind} network: the tensor layers.0.weight is "
        f"{np.dtype(dtype)}; allowed dtypes: float32, float64"
    )
    with pytest.raises(ValueError, match=message):
        load_policy(directory)


def test_a_key_given_twice_in_policy_json_is_refused(tmp_path):
    directory = agent_copy(tmp_path)
    text = (directory / "policy.json").read_text()
    (directory / "policy.json").write_text(
        text.replace('"kind": "ppo",', '"kind": "ppo",\n  "kind": "ppo-residual",')
    )
    with pytest.raises(ValueError, match="policy.json is not a valid policy file: dup"):
        load_policy(directory)
