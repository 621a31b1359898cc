"""No command destroys what the user made: the rule of every output folder.

A command writes only into a folder that is absent, empty, or marked as an
earlier output of the same command (``formation_env.storage.output_folder``); its
``--out`` stays apart from its inputs and the working directory; every
command that writes a folder holds the same lock, and leaves no lock file;
a killed swap is restored. A hypothesis suite runs the writers over every
kind of ``--out`` and holds that no file the command did not write is
removed or changed; then each defect this rule fixed has a test of its own.
"""

from __future__ import annotations

import contextlib
import errno
import io
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tiny_recipes import TINY, TINY_PPO

from formation_env.cli import main
from formation_env.storage.output_folder import MARKER, folder_lock, read_marker

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "agents" / "models"

RUN = ["run", "--policy", "rhlf", "--scenario", "straight", "--no-compare"]
RUN += ["--animation", "none", "--no-progress", "--option", "max_cycles=3"]
EVALUATE = ["evaluate", "--policy", "rhlf", "--scenarios", "straight"]
EVALUATE += ["--no-progress", "--option", "max_cycles=3"]
SHOW = ["scenario", "show", "straight"]
COMMANDS = {"run": RUN, "evaluate": EVALUATE, "scenario show": SHOW}
"""Quick invocations of the writers, without their ``--out``."""


def snapshot(root: Path) -> dict[str, object]:
    """Every path under ``root``: a file's bytes, a link's target, or a folder."""
    found: dict[str, object] = {}
    for base, dirs, files in os.walk(root):
        for name in (*dirs, *files):
            path = Path(base) / name
            key = path.relative_to(root).as_posix()
            if path.is_symlink():
                found[key] = ("link", os.readlink(path))
            elif path.is_dir():
                found[key] = "folder"
            else:
                found[key] = path.read_bytes()
    return found


def outside(tree: dict[str, object], folder: str) -> dict[str, object]:
    """``tree`` without ``folder`` and what it holds."""
    return {
        k: v for k, v in tree.items() if k != folder and not k.startswith(folder + "/")
    }


def call(argv: list[str]) -> tuple[int, str]:
    """``formation ARGV`` in this process: its exit code and its stderr."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main(argv)
        except SystemExit as stop:
            code = int(stop.code or 0)
    return code, err.getvalue()


def refusal(code: int, err: str, command: str) -> str:
    """The one error line of a refused command (exit 2, no traceback)."""
    assert code == 2, err
    assert "Traceback" not in err, err
    line = err.strip().splitlines()[-1]
    assert line.startswith(f"formation {command}: error: "), err
    return line


# ------------------------------------------------------------- the states


def copy_agent(where: Path, marked: bool = True) -> Path:
    """A copy of the shipped gain-schedule agent (numpy only), marked or not."""
    shutil.copytree(MODELS / "gain-schedule", where)
    if not marked:
        (where / MARKER).unlink(missing_ok=True)
    return where


def user_folder(where: Path, names: list[str], data: bytes) -> None:
    """A user's folder: ``names`` (some under a subfolder), each holding ``data``."""
    for k, name in enumerate(names):
        path = where / ("sub" if k % 2 else "") / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)


STATES = (
    "absent",
    "empty",
    "user",
    "ours",
    "ours+user",
    "other",
    "agent",
    "symlink",
    ".",
    "''",
    "training",
)
"""What ``--out`` is: absent; empty; a user's folder; an earlier output of the
same command (and with a user's file added); one of another command; an
agent folder (also given as ``--policy``); a symlink to a folder; the working
directory, spelt ``.`` and ``''``; a folder a running ``train`` holds."""

ACCEPTED = ("absent", "empty", "ours", "symlink")
"""The states the command writes into; it refuses every other."""

NAME = st.text("abcdefghij_-", min_size=1, max_size=8).map(lambda s: s + ".tex")


def prepare(state: str, command: str, root: Path, names: list[str], data: bytes):
    """Make ``state`` under ``root``: the ``--out`` value, and the argv to run."""
    out = root / "work" / "out"
    (root / "work").mkdir()
    (root / "work" / "draft.tex").write_bytes(data)  # a user's file beside
    argv = COMMANDS[command]
    if state == "empty":
        out.mkdir()
    elif state == "user":
        user_folder(out, names, data)
    elif state in ("ours", "ours+user"):
        assert call([*argv, "--out", str(out)])[0] == 0
        if state == "ours+user":
            user_folder(out, names, data)
    elif state == "other":
        other = "evaluate" if command != "evaluate" else "scenario show"
        assert call([*COMMANDS[other], "--out", str(out)])[0] == 0
    elif state == "agent":  # one trained before the marker, and the policy run
        copy_agent(out, marked=False)
        argv = [str(out) if w == "rhlf" else w for w in argv]
    elif state == "symlink":
        (root / "elsewhere").mkdir()
        out.symlink_to(root / "elsewhere", target_is_directory=True)
    elif state in (".", "''"):
        return ("." if state == "." else ""), argv
    elif state == "training":
        out.mkdir()
        (out / MARKER).write_text('{"command": "formation train"}\n')
        (out / "checkpoints").mkdir()
        (out / "checkpoints" / "step_0000000128.zip").write_bytes(data)
    return str(out), argv


@settings(max_examples=45)
@given(
    state=st.sampled_from(STATES),
    command=st.sampled_from(sorted(COMMANDS)),
    names=st.lists(NAME, min_size=1, max_size=3, unique=True),
    data=st.binary(max_size=64),
)
def test_no_command_removes_a_file_it_did_not_write(state, command, names, data):
    pytest.importorskip("matplotlib")
    here = os.getcwd()
    with tempfile.TemporaryDirectory() as name:
        root = Path(name).resolve()
        out, argv = prepare(state, command, root, names, data)
        before = snapshot(root)
        held = folder_lock(Path(out), "formation train")
        os.chdir(root / "work")
        try:
            with held if state == "training" else contextlib.nullcontext():
                code, err = call([*argv, "--out", out])
        finally:
            os.chdir(here)
        after = snapshot(root)
        if state in ACCEPTED:
            assert code == 0, err
            written = "elsewhere" if state == "symlink" else "work/out"
            # nothing outside --out changed: no lock, no staging folder left
            assert outside(after, written) == outside(before, written)
            assert read_marker(root / written)["command"] == f"formation {command}"
        else:
            line = refusal(code, err, command.split()[0])
            assert after == before, line  # nothing written, nothing removed
        if state == "training":
            assert "in use by another command (formation train" in err


# ------------------------------------------------- section 2, one by one


@pytest.mark.parametrize("command", ["run", "evaluate", "compare"])
def test_2_1_a_users_folder_is_refused_not_replaced(tmp_path, command):
    folder = tmp_path / "d"
    folder.mkdir()
    (folder / "thesis.tex").write_text("draft")
    argv = {
        "run": RUN,
        "evaluate": EVALUATE,
        "compare": ["compare", "--policy", "rhlf", "--seeds", "1", "--no-progress"],
    }[command]
    line = refusal(*call([*argv, "--out", str(folder)]), command)
    assert "did not write (thesis.tex)" in line and "give a new or empty folder" in line
    assert (folder / "thesis.tex").read_text() == "draft"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]


@pytest.mark.parametrize("command", ["run", "evaluate"])
@pytest.mark.parametrize("inside", [False, True])
def test_2_2_the_agent_evaluated_is_never_the_out(tmp_path, command, inside):
    agent = copy_agent(tmp_path / "myagent", marked=False)  # one trained before
    before = snapshot(tmp_path)
    out = agent / "eval" if inside else agent
    argv = [*(RUN if command == "run" else EVALUATE), "--out", str(out)]
    argv[argv.index("rhlf")] = str(agent)
    line = refusal(*call(argv), command)
    assert f"overlaps the policy {agent}" in line
    assert snapshot(tmp_path) == before


@pytest.fixture
def tiny_ppo(tmp_path):
    pytest.importorskip("stable_baselines3")
    path = tmp_path / "tiny.yaml"
    path.write_text(TINY_PPO)
    return path


def test_2_3_a_run_cannot_take_the_folder_a_training_holds(
    tmp_path, tiny_ppo, monkeypatch
):
    import formation_env.agents.training as training

    out = tmp_path / "X"
    training.train("random", 256, out, seed=1, config=tiny_ppo, progress=False)
    before = snapshot(out)
    seen = {}
    make = training.make_vec_env

    def meanwhile(*args, **kwargs):  # runs while train holds X: a run on X
        seen["run"] = call([*RUN, "--out", str(out)])
        seen["evaluate"] = call([*EVALUATE, "--out", str(out)])
        return make(*args, **kwargs)

    monkeypatch.setattr(training, "make_vec_env", meanwhile)
    training.train(
        "random",
        512,
        out,
        seed=1,
        config=tiny_ppo,
        progress=False,
        resume=True,
        trust_pickles=True,
    )
    for command in ("run", "evaluate"):
        line = refusal(*seen[command], command)
        assert "in use by another command (formation train, pid" in line
    after = snapshot(out)  # train went on to its end: its agent and checkpoints
    for name in (MARKER, "model.zip", "policy.safetensors", "checkpoints/run.json"):
        assert name in after
    assert after["train.json"] != before["train.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["X", "tiny.yaml"]  # no lock


def test_2_4_a_run_killed_between_its_renames_gets_its_results_back(tmp_path):
    out = tmp_path / "X"
    assert call([*RUN, "--out", str(out)])[0] == 0
    earlier = snapshot(out)
    os.rename(out, tmp_path / f".X.old-{99999}")  # as a kill there leaves it
    (tmp_path / "nan.py").write_text(
        "import numpy as np\n\nclass P:\n    def act(self, obs):\n"
        "        return np.full((len(obs), 2), np.nan)\n\npolicy = P()\n"
    )
    argv = [*RUN, "--out", str(out)]
    argv[argv.index("rhlf")] = f"{tmp_path / 'nan.py'}:policy"
    refusal(*call(argv), "run")  # the next run fails after its start
    assert snapshot(out) == earlier  # the earlier results are back, whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["X", "nan.py"]


def test_2_4_a_run_killed_after_its_renames_leaves_nothing_behind(tmp_path):
    out = tmp_path / "X"
    assert call([*RUN, "--out", str(out)])[0] == 0
    shutil.copytree(out, tmp_path / ".X.old-99999")  # the results it replaced
    assert call([*RUN, "--out", str(out)])[0] == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["X"]


def test_2_no_lock_file_is_left_by_any_writer(tmp_path, tiny_ppo):
    for k, argv in enumerate(COMMANDS.values()):
        assert call([*argv, "--out", str(tmp_path / f"o{k}")])[0] == 0
    code, err = call(
        ["train", "--scenario", "random", "--timesteps", "256", "--config"]
        + [str(tiny_ppo), "--no-progress", "--out", str(tmp_path / "agent")]
    )
    assert code == 0, err
    locks = [p for p in tmp_path.rglob("*") if p.name.endswith(".lock")]
    assert locks == []
    assert read_marker(tmp_path / "agent") == {"command": "formation train"}


def test_2_a_training_refuses_a_users_folder_and_another_commands(tmp_path, tiny_ppo):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    assert call([*EVALUATE, "--out", str(tmp_path / "ev")])[0] == 0
    before = snapshot(tmp_path)
    for folder in (mine, tmp_path / "ev"):
        for flag in ([], ["--overwrite"]):
            argv = ["train", "--scenario", "random", "--timesteps", "256"]
            argv += ["--config", str(tiny_ppo), "--no-progress", *flag]
            line = refusal(*call([*argv, "--out", str(folder)]), "train")
            assert "give a new or empty folder" in line or "give another --out" in line
    assert snapshot(tmp_path) == before


# --------------------------------------------------------------- section 5


@pytest.fixture
def read_only(monkeypatch):
    """Make everything under a folder read-only (as a read-only disk; root
    ignores permissions): creating a file or folder there fails with EROFS."""
    roots: list[Path] = []
    real_open, real_mkdir = os.open, os.mkdir

    def blocked(path) -> bool:
        where = Path(os.fsdecode(path)).absolute()
        return any(r == where or r in where.parents for r in roots)

    def fake_open(path, flags, *args, **kwargs):
        if flags & (os.O_CREAT | os.O_WRONLY | os.O_RDWR) and blocked(path):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))
        return real_open(path, flags, *args, **kwargs)

    def fake_mkdir(path, *args, **kwargs):
        if blocked(path):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))
        return real_mkdir(path, *args, **kwargs)

    monkeypatch.setattr(os, "open", fake_open)
    monkeypatch.setattr(os, "mkdir", fake_mkdir)
    return roots.append


def test_5_a_read_only_disk_is_one_line_for_scenario_show(tmp_path, read_only):
    read_only(tmp_path)
    line = refusal(*call([*SHOW, "--out", str(tmp_path / "s")]), "scenario")
    assert "cannot write --out" in line and "Read-only file system" in line


def test_5_a_full_disk_in_scenario_show_is_one_line_and_leaves_nothing(
    tmp_path, monkeypatch
):
    pytest.importorskip("matplotlib")
    import formation_env.cli.scenario as scenario

    def full(fig, path):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    monkeypatch.setattr(scenario, "_save", full)
    line = refusal(*call([*SHOW, "--out", str(tmp_path / "s")]), "scenario")
    assert "No space left on device" in line
    assert list(tmp_path.iterdir()) == []


def test_5_optimum_refuses_a_read_only_out_before_the_solve(
    tmp_path, read_only, monkeypatch
):
    import formation_env.cli.optimum as optimum

    solved = []
    monkeypatch.setattr(
        optimum, "episode_optimum", lambda *a, **k: solved.append(a) or 1 / 0
    )
    read_only(tmp_path)
    argv = ["optimum", "--scenario", "straight", "--option", "max_cycles=3"]
    line = refusal(*call([*argv, "--out", str(tmp_path / "opt")]), "optimum")
    assert "Read-only file system" in line
    assert solved == []


def test_5_train_on_a_read_only_disk_is_one_line(tmp_path, read_only, tiny_ppo):
    read_only(tmp_path / "ro")
    argv = ["train", "--scenario", "random", "--timesteps", "256", "--config"]
    argv += [str(tiny_ppo), "--no-progress", "--out", str(tmp_path / "ro" / "agent")]
    line = refusal(*call(argv), "train")
    assert "Read-only file system" in line


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_5_a_name_too_long_is_one_line(tmp_path, command):
    prog = command.split()[0]
    argv = COMMANDS[command]
    line = refusal(*call([*argv, "--out", str(tmp_path / ("x" * 300))]), prog)
    assert "its name is 300 characters, at most" in line
    deep = tmp_path / ("z" * 300) / "out"
    line = refusal(*call([*argv, "--out", str(deep)]), prog)
    assert "File name too long" in line
    assert list(tmp_path.iterdir()) == []


def test_5_figures_dir_equal_to_out_is_refused(tmp_path):
    out = tmp_path / "out"
    for figures in (out, out / "figs"):
        argv = [*RUN, "--out", str(out), "--figures-dir", str(figures)]
        line = refusal(*call(argv), "run")
        assert "is --out" in line and "holds the figures already" in line
    assert list(tmp_path.iterdir()) == []


def test_5_a_closed_pipe_keeps_the_outputs_and_prints_no_traceback(tmp_path):
    pytest.importorskip("matplotlib")
    out = tmp_path / "out"
    command = [sys.executable, "-m", "formation_env.cli", *RUN, "--out", str(out)]
    shell = f"{shlex.join(command)} | head -1; exit ${{PIPESTATUS[0]}}"
    done = subprocess.run(
        ["bash", "-c", shell], capture_output=True, text=True, timeout=300, cwd=ROOT
    )
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr and "Broken pipe" not in done.stderr
    assert len(done.stdout.splitlines()) == 1
    assert (out / "metrics.json").is_file() and read_marker(out) is not None


# --------------------------------------------------------------- section 6


@pytest.mark.parametrize("spelling", [".", ""])
def test_6_the_working_directory_is_refused_up_front(tmp_path, monkeypatch, spelling):
    work = tmp_path / "work"
    work.mkdir()
    (work / "draft.tex").write_text("mine")
    monkeypatch.chdir(work)
    before = snapshot(tmp_path)
    line = refusal(*call([*RUN, "--out", spelling]), "run")
    assert "is the working directory or holds it" in line
    assert snapshot(tmp_path) == before  # no ..staging-* left, nothing replaced


def test_6_a_symlinked_out_is_written_through_and_stays_a_link(tmp_path):
    real = tmp_path / "real"
    link = tmp_path / "link"
    real.mkdir()
    link.symlink_to(real, target_is_directory=True)
    for _ in range(2):  # into an empty folder, then over its own earlier output
        assert call([*RUN, "--out", str(link)])[0] == 0
        assert link.is_symlink() and os.readlink(link) == str(real)
        assert (real / "metrics.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link", "real"]


# --------------------------------------------------------------- section 7


def test_7_the_shipped_agents_are_marked_as_training_outputs():
    folders = sorted(p for p in MODELS.iterdir() if p.is_dir())
    assert folders
    for folder in folders:
        assert read_marker(folder) == {"command": "formation train"}, folder


def documented_retrain_commands() -> list[str]:
    """Every ``formation train ... --out agents/models/NAME`` of the README and docs."""
    found = []
    for page in (ROOT / "README.md", *(ROOT / "docs").glob("*.md")):
        for line in page.read_text().splitlines():
            command = line.split("#")[0].strip()
            if command.startswith("formation train") and "agents/models/" in command:
                found.append(command)
    return sorted(set(found))


def test_7_every_shipped_agent_has_a_documented_retrain_command():
    commands = documented_retrain_commands()
    named = {re.search(r"agents/models/([\w-]+)", c).group(1) for c in commands}
    assert named == {p.name for p in MODELS.iterdir() if p.is_dir()}


@pytest.mark.parametrize(
    "command",
    documented_retrain_commands(),
    ids=lambda c: c.split("agents/models/")[1].split()[0],
)
def test_7_the_documented_retrain_commands_work_and_leave_no_litter(tmp_path, command):
    pytest.importorskip("stable_baselines3")
    words = shlex.split(command)[1:]
    shipped = Path(words[words.index("--out") + 1])
    kind = words[words.index("--kind") + 1] if "--kind" in words else "ppo"
    config, budget = TINY[kind][0], str(TINY[kind][1])
    (tmp_path / "tiny.yaml").write_text(config)
    models = tmp_path / "models"
    shutil.copytree(ROOT / shipped, models / shipped.name)  # the shipped folder
    (models / shipped.name / ".lock").touch()  # as earlier versions left it
    words[words.index("--out") + 1] = str(models / shipped.name)
    words[words.index("--timesteps") + 1] = budget
    code, err = call([*words, "--config", str(tmp_path / "tiny.yaml")])
    assert code == 0, err
    assert sorted(p.name for p in models.iterdir()) == [shipped.name]  # no lock
    folder = models / shipped.name
    assert read_marker(folder) == {"command": "formation train"}
    assert not [p for p in folder.rglob("*") if p.name.endswith(".lock")]
