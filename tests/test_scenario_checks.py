"""Scenario values that were accepted wrongly, tracebacks, and the README's promises.

One test per defect: hangs and unbounded memory (each ends at once with one
line), tracebacks where one line belongs, wrong results accepted, and what
the README and the commands promise (one torch thread for inference, the
next-step commands they print work).
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from formation_env import cli
from formation_env.scenarios.builtin import circle, paper, random, straight
from formation_env.scenarios.file import ScenarioFileError, load_scenario
from formation_env.scenarios.path import LeaderPath
from formation_env.scenarios.reference import LimitViolation
from formation_env.scenarios.scenario import Scenario

ROOT = Path(__file__).resolve().parents[1]

BASE = """\
robots: 3
path:
  speed: 0.3
{start}  segments:
    - straight: {{length: 12}}
{segments}shapes:
  a: {{family: collateral}}
  b: {{family: sequential}}
formation: {{initial: a{switches}}}
{extra}"""


def scenario_file(
    tmp_path: Path,
    start: str = "",
    segments: str = "",
    switches: str = "",
    extra: str = "",
) -> Path:
    """A small scenario file: 12 m straight, then ``segments``; shapes a and b."""
    path = tmp_path / "s.yaml"
    path.write_text(
        BASE.format(start=start, segments=segments, switches=switches, extra=extra)
    )
    return path


def test_the_base_file_is_accepted(tmp_path):
    assert load_scenario(scenario_file(tmp_path)).n_robots == 3


# ------------------------------------------------ 4. hangs and unbounded memory


def test_fit_to_limits_refuses_a_stretch_beyond_the_step_cap_before_allocating():
    # It used to allocate 29 GiB (98 at other sizes) before the step cap; run
    # in a child with 3 GB of address space, so the old way fails there.
    code = textwrap.dedent(
        """
        import resource
        resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))
        from formation_env.scenarios.reference import LimitViolation
        from formation_env.scenarios.builtin import circle
        try:
            circle(n_robots=12, spacing=1e4)
        except LimitViolation as error:
            print(error)
        """
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr[-500:]
    assert "control steps of 0.1 s, above the limit of 1,000,000" in done.stdout
    assert "narrow the formation" in done.stdout


def test_optimum_reports_every_solve_with_the_time_left(tmp_path, capsys):
    pytest.importorskip("casadi")
    argv = ["optimum", "--scenario", "straight", "--option", "max_cycles=8"]
    argv += ["--starts", "hold", "--out", str(tmp_path / "o")]
    assert cli.main(argv) == 0
    lines = capsys.readouterr().err.splitlines()
    solves = [line for line in lines if "solve " in line]
    # 2 followers from one start, then the 3 joint stages (R3 follows R2).
    assert len(solves) == 5, lines
    assert "solve 1/5 (graph order, robot_2 from hold)" in solves[0]
    assert all(line.startswith("formation optimum: ") for line in lines)
    assert "s of solves left" in solves[0] and solves[-1].endswith("done")


def test_optimum_warns_of_a_large_episode_and_refuses_a_huge_one():
    pytest.importorskip("casadi")
    from dataclasses import replace

    from formation_env.evaluation import optimum

    motion = optimum.record_motion("straight", 0, {"n_robots": 8, "max_cycles": 5})
    assert optimum.check_problem_size(motion) is None

    def longer(steps: int) -> Any:
        return replace(motion, leader=np.zeros((steps + 1, 3)))

    assert "warning: J* of 7 followers over 600 steps" in str(
        optimum.check_problem_size(longer(600))
    )
    with pytest.raises(ValueError, match="at most 100,000 follower-steps"):
        optimum.check_problem_size(longer(20_000))


# ------------------------------------------------- 5. one line, no traceback


def test_a_waypoint_at_1e300_is_one_line(tmp_path):
    wp = "    - waypoints: {radius: 3, points: [[1.0e+300, 10]]}\n"
    with pytest.raises(ScenarioFileError, match=r"points\[0\]\[0\]: must be a fin"):
        load_scenario(scenario_file(tmp_path, segments=wp))


def test_evaluate_when_every_episode_fails_says_why_in_one_line(
    tmp_path, monkeypatch, capsys
):
    (tmp_path / "nan_policy.py").write_text(
        "import numpy as np\n"
        "class NaN:\n"
        "    def act(self, obs):\n"
        "        return np.full(np.shape(obs)[:-1] + (2,), np.nan)\n"
        "policy = NaN()\n"
    )
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out"  # an earlier evaluate's output, to be left as it was
    argv = ["evaluate", "--policy", "rhlf", "--scenarios", "straight"]
    argv += ["--seeds", "2", "--option", "max_cycles=5", "--out", str(out)]
    assert cli.main(argv) == 0
    earlier = {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    capsys.readouterr()
    argv[argv.index("rhlf")] = "nan_policy:policy"
    assert cli.main(argv) == 1
    printed = capsys.readouterr()
    assert printed.err.count("\n") == 1, printed.err
    assert printed.err.startswith("formation evaluate: error: every episode failed")
    assert "nan_policy:policy on straight seed 0: ValueError:" in printed.err
    assert "with finite entries" in printed.err
    assert "Traceback" not in printed.out + printed.err
    assert {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()} == earlier


# ------------------------------------------------ 6. wrong results accepted


def test_a_formation_switch_within_a_step_is_refused(tmp_path):
    switch = ", switches: [{start: 10.0, end: 10.05, shape: b}]"
    path = scenario_file(tmp_path, switches=switch)
    with pytest.raises(LimitViolation, match=r"moves [\d.]+ m from t = 10.00 s"):
        load_scenario(path)
    # Fitting cannot help: no slow-down it tries makes the switch followable.
    with pytest.raises(LimitViolation, match="times v_max dt"):
        load_scenario(path, check=False).reference(0.1)
    # Over a few steps the same switch is fine.
    slow = ", switches: [{start: 5.0, end: 35.0, shape: b}]"
    assert load_scenario(scenario_file(tmp_path, switches=slow)).n_robots == 3


@pytest.mark.parametrize(
    ("where", "text", "message"),
    [
        ("extra", "start: {noise: [1.0e+300, 0]}", r"start.noise\[0\]: .* <= 1000"),
        ("extra", "start: {noise: [0, 1.0e+300]}", r"start.noise\[1\]: .* <= 1000"),
        ("extra", "realism: {pose_noise: 1.0e+300}", "pose_noise: .* <= 1000"),
        ("extra", "realism: {actuator_noise: [0, 1.0e+300]}", r"noise\[1\]: .*1000"),
        ("start", "  start: [1.0e+300, 0, 0]\n", r"start\[0\]: .* <= 1e\+06"),
    ],
)
def test_noise_and_a_start_of_1e300_are_refused(tmp_path, where, text, message):
    path = scenario_file(tmp_path, **{where: text})
    with pytest.raises(ScenarioFileError, match=message):
        load_scenario(path)


def test_noise_and_a_start_of_1e300_are_refused_by_the_builders():
    with pytest.raises(ValueError, match=r"initial_noise must be two finite stds"):
        straight(initial_noise=(1e300, 0.0))
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match=r"noise_range .* <= 1000"):
        random(rng, noise_range=(0.0, 1e300))
    with pytest.raises(ValueError, match="spacing must be a number > 0"):
        circle(spacing=1e300)
    near = straight()
    far = LeaderPath((1e300, 0.0, 0.0), near.path.speed, near.path.turn_rate)
    with pytest.raises(ValueError, match="the path's start must lie within 1e"):
        Scenario("far", far, near.schedule, near.graph, near.duration)


def test_a_tiny_waypoint_radius_is_refused_not_its_turns_dropped(tmp_path):
    turns = "    - waypoints: {radius: 1.0e-300, points: [[20, 10], [30, 0]]}\n"
    with pytest.raises(ScenarioFileError, match="its constant turn rate lasts 0.000"):
        load_scenario(scenario_file(tmp_path, segments=turns))


@pytest.mark.parametrize(
    ("vertices", "message"),
    [
        ([["1", "2"], [3, 4], [5, 2]], "must be a list of .x, y. vertices, numbers"),
        ([[True, 0], [3, 4], [5, 2]], "must be a list of .x, y. vertices, numbers"),
        ([[1e300, 0], [0, 1e300], [-1e300, -1e300]], r"within 1e\+06 m"),
    ],
)
def test_obstacle_vertices_must_be_numbers_and_have_an_area(
    tmp_path, vertices, message
):
    with pytest.raises(ValueError, match=message):
        straight(obstacles=[vertices])
    extra = "obstacles: " + json.dumps([vertices]).replace("1e+", "1.0e+") + "\n"
    with pytest.raises(ScenarioFileError, match=message):
        load_scenario(scenario_file(tmp_path, extra=extra))


def test_robots_started_on_each_other_are_refused(tmp_path):
    poses = "start: {poses: [[0, 0, 0], [1, 1, 0], [1, 1, 90]]}"
    with pytest.raises(
        ScenarioFileError,
        match=r"start.poses: .*R2 and R3 0 m apart: robots must start at least 0.01",
    ):
        load_scenario(scenario_file(tmp_path, extra=poses))
    with pytest.raises(ValueError, match="R1 and R2 0.005 m apart"):
        paper(initial_poses=[[1, 1, 0], [1.005, 1, 0], [1, 0, 0]])
    assert paper(initial_poses=[[1, 1, 0], [1.01, 1, 0], [1, 0, 0]]).n_robots == 3


def test_scenario_check_bounds_dt(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["scenario", "check", "paper", "--dt", "1e300"])
    assert exit_info.value.code == 2
    assert "--dt must be a number of seconds in (0, 1], got 1e+300" in (
        capsys.readouterr().err
    )
    with pytest.raises(ValueError, match=r"dt must be a number of seconds in \(0, 1"):
        straight().reference(1e300)


# ------------------------------------------ 7. what the README promises


@pytest.fixture
def torch_threads():
    """torch's threads, set to 2 for the test and restored after it."""
    torch = pytest.importorskip("torch")
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    yield torch
    torch.set_num_threads(before)


def test_torch_inference_runs_on_one_thread_unless_asked(torch_threads, monkeypatch):
    from formation_env.evaluation import resolve_policy

    monkeypatch.delenv("FORMATION_TORCH_THREADS", raising=False)
    resolve_policy("ppo")
    assert torch_threads.get_num_threads() == 1
    torch_threads.set_num_threads(2)
    resolve_policy("ppo-residual")
    assert torch_threads.get_num_threads() == 1
    torch_threads.set_num_threads(2)
    monkeypatch.setenv("FORMATION_TORCH_THREADS", "0")  # torch's own setting
    resolve_policy("ppo")
    assert torch_threads.get_num_threads() == 2
    monkeypatch.setenv("FORMATION_TORCH_THREADS", "3")
    resolve_policy("ppo-residual")
    assert torch_threads.get_num_threads() == 3
    monkeypatch.setenv("FORMATION_TORCH_THREADS", "many")
    with pytest.raises(ValueError, match="FORMATION_TORCH_THREADS must be an integer"):
        resolve_policy("ppo")


def test_an_rllib_agent_is_refused_naming_the_flag(tmp_path, monkeypatch, capsys):
    agent = tmp_path / "rllib"
    agent.mkdir()
    (agent / "rllib_policy.json").write_text("{}")
    argv = ["evaluate", "--policy", str(agent), "--out", str(tmp_path / "e")]
    with pytest.raises(SystemExit):
        cli.main(argv)
    assert "add --trust-pickles to the command" in capsys.readouterr().err
    # The command the RLlib trainer prints has the flag, and parses.
    from types import SimpleNamespace

    import formation_env.cli.rllib as arguments

    done = SimpleNamespace(out=agent, iterations=1, agent_steps=2, seconds=1.0)
    monkeypatch.setattr(arguments, "train_rllib", lambda **_: done)
    args = SimpleNamespace(iterations=1, out=str(agent), progress=False)
    assert arguments.run_rllib_training(args) == 0
    printed = capsys.readouterr().out
    command = printed.split("evaluate with: formation ")[1].split(":")[0].split()
    assert command == ["evaluate", "--policy", str(agent), "--trust-pickles"]
    cli.build_parser().parse_args(command)
