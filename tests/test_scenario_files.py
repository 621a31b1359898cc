"""Scenario files: the shipped ones, the built-ins defined by files, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import formation_env
from formation_env.cli.app import main
from formation_env.scenarios import builtin as scenarios
from formation_env.scenarios.file import (
    SCENARIO_FILES,
    ScenarioFileError,
    load_scenario,
)

SHIPPED = sorted(SCENARIO_FILES.glob("*.yaml"))


@pytest.mark.parametrize("name", ["paper", "fig1"])
def test_builtin_written_as_a_file_is_the_builtin_bit_for_bit(name):
    built = getattr(scenarios, name)()
    read = load_scenario(SCENARIO_FILES / f"{name}.yaml")
    for a, b in zip(built.reference(0.1), read.reference(0.1), strict=True):
        assert np.array_equal(a, b)
    assert built.duration == read.duration and built.initial_noise == read.initial_noise
    rng_a, rng_b = np.random.default_rng(3), np.random.default_rng(3)
    assert np.array_equal(
        built.start_poses(built.reference(0.1), rng_a),
        read.start_poses(read.reference(0.1), rng_b),
    )


def test_each_builtin_is_defined_once(monkeypatch):
    """A built-in is a builder or a shipped file, never both.

    The shipped files named after a built-in are exactly the ones its
    builder reads; every other built-in is defined by its builder alone.
    """
    read: list[str] = []

    def recording(path, *args, **kwargs):
        read.append(Path(path).stem)
        return load_scenario(path, *args, **kwargs)

    monkeypatch.setattr(scenarios, "load_scenario", recording)
    scenarios._shipped.cache_clear()
    try:
        for spec in scenarios.SCENARIOS.values():
            spec.build(np.random.default_rng(0), {})
    finally:
        scenarios._shipped.cache_clear()
    named_files = {path.stem for path in SHIPPED} & set(scenarios.SCENARIOS)
    assert named_files == set(read) == {"paper", "fig1"}


@pytest.mark.parametrize("path", SHIPPED, ids=[p.name for p in SHIPPED])
def test_every_shipped_file_runs_as_parallel_env(path):
    env = formation_env.parallel_env(scenario=str(path), max_cycles=5)
    observations, _ = env.reset(seed=0)
    while env.agents:
        observations, *_ = env.step({a: np.zeros(2, np.float32) for a in env.agents})


def test_paper_file_episode_equals_paper():
    def rollout(scenario):
        env = formation_env.parallel_env(scenario, max_cycles=50)
        obs, _ = env.reset(seed=1)
        out = []
        while env.agents:
            obs, rewards, *_ = env.step({a: np.array([0.3, 0.1]) for a in env.agents})
            out.append(list(rewards.values()))
        return out

    assert rollout("paper") == rollout(str(SCENARIO_FILES / "paper.yaml"))


GOOD = """\
robots: 3
path:
  speed: 0.3
  segments:
    - straight: {length: 3.0}
    - arc: {radius: 4.0, angle: 45.0}
    - waypoints: {radius: 3.0, points: [[10.0, 10.0]]}
shapes:
  a: {family: wedge}
  b: {offsets: [[-1.0, 0.0], [-2.0, 0.0]]}
formation:
  initial: a
  switches:
    - {start: 5.0, end: 15.0, shape: b}
graph: [[1], [1, 2]]
start:
  noise: [0.1, 5.0]
obstacles: [[[20, 20], [21, 20], [21, 21]]]
realism: {pose_noise: [0.0, 0.01], delay: 1}
"""


def _write(tmp_path, text):
    path = tmp_path / "s.yaml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("last", "quoted"),
    [
        ("    - straight: {length: 0.3}\n", "half of path.ramp (1.5 s of the 3 s ramp"),
        ("", "not longer than path.ramp (3 s: half of the ramp into it"),
    ],
)
def test_a_piece_too_short_for_its_ramps_quotes_the_ramp_it_has(
    tmp_path, last, quoted
):
    text = GOOD.replace(
        "    - arc: {radius: 4.0, angle: 45.0}\n"
        "    - waypoints: {radius: 3.0, points: [[10.0, 10.0]]}\n",
        "    - arc: {radius: 4.0, angle: 45.0}\n" + last
        if last
        else "    - arc: {radius: 0.8, angle: 45.0}\n    - straight: {length: 3.0}\n",
    )
    with pytest.raises(ScenarioFileError) as error:
        load_scenario(_write(tmp_path, text))
    message = str(error.value)
    assert quoted in message, message
    assert "(1.5 s)" not in message


def test_the_good_file_loads(tmp_path):
    scenario = load_scenario(_write(tmp_path, GOOD))
    assert scenario.n_robots == 3 and scenario.name == "s"
    assert scenario.realism_ranges.delay == (1.0, 1.0)


# (replace this line of GOOD, by this one) -> words the error must contain
BAD = [
    ("robots: 3", "robots: 13", ["line 1", "robots", "2 to 12"]),
    ("robots: 3", "robots: three", ["robots", "integer"]),
    ("robots: 3", "robots: true", ["robots", "integer"]),
    ("  speed: 0.3", "  speed: -0.3", ["line 3", "path.speed", "> 0"]),
    ("  speed: 0.3", "  speed: .nan", ["path.speed", "finite"]),
    ("  speed: 0.3", '  speed: "fast"', ["path.speed", "number"]),
    ("  speed: 0.3", "  sped: 0.3", ["path", "unknown", "sped"]),
    (
        "    - straight: {length: 3.0}",
        "    - straight: {length: 0}",
        ["line 5", "segments[0].straight.length"],
    ),
    (
        "    - straight: {length: 3.0}",
        "    - straight: {length: 3, duration: 2}",
        ["segments[0].straight", "exactly one"],
    ),
    (
        "    - straight: {length: 3.0}",
        "    - curve: {length: 3}",
        ["segments[0]", "unknown"],
    ),
    (
        "    - straight: {length: 3.0}",
        "    - straight: {length: 0.5}",
        ["segments[0].straight", "path.ramp"],
    ),
    (
        "    - arc: {radius: 4.0, angle: 45.0}",
        "    - arc: {radius: 4.0, angle: 0}",
        ["line 6", "arc.angle"],
    ),
    (
        "    - arc: {radius: 4.0, angle: 45.0}",
        "    - arc: {radius: 4.0}",
        ["arc", "missing", "angle"],
    ),
    ("points: [[10.0, 10.0]]", "points: [[10.0]]", ["points[0]", "exactly 2"]),
    ("points: [[10.0, 10.0]]", "points: [[3.5, 0.5]]", ["points[0]", "turning circle"]),
    (
        "  a: {family: wedge}",
        "  a: {family: blob}",
        ["line 9", "shapes.a.family", "wedge"],
    ),
    (
        "  a: {family: wedge}",
        "  a: {family: wedge, offsets: [[0, 1], [0, 2]]}",
        ["shapes.a", "exactly one"],
    ),
    (
        "  b: {offsets: [[-1.0, 0.0], [-2.0, 0.0]]}",
        "  b: {offsets: [[-1.0, 0.0]]}",
        ["shapes.b.offsets", "2 rows"],
    ),
    ("  initial: a", "  initial: c", ["formation.initial", "['a', 'b']"]),
    (
        "    - {start: 5.0, end: 15.0, shape: b}",
        "    - {start: 5.0, end: 4.0, shape: b}",
        ["line 14", "switches[0].end", "> 5"],
    ),
    ("graph: [[1], [1, 2]]", "graph: [[1], [1, 3]]", ["line 15", "graph", "R3"]),
    ("graph: [[1], [1, 2]]", "graph: ring", ["graph", "star", "chain"]),
    ("  noise: [0.1, 5.0]", "  noise: [0.1, -5.0]", ["start.noise[1]", ">= 0"]),
    (
        "obstacles: [[[20, 20], [21, 20], [21, 21]]]",
        "obstacles: [[[20, 20]]]",
        ["line 18", "obstacles"],
    ),
    (
        "realism: {pose_noise: [0.0, 0.01], delay: 1}",
        "realism: {delay: 1.5}",
        ["realism.delay", "integers"],
    ),
    (
        "realism: {pose_noise: [0.0, 0.01], delay: 1}",
        "realism: {pose_noise: [0.02, 0.01]}",
        ["realism.pose_noise", "lo <= hi"],
    ),
    ("robots: 3", "robots: 3\nrobots: 4", ["line 2", "duplicate key 'robots'"]),
    ("robots: 3", "robots: [3", ["not valid YAML"]),
    ("robots: 3", "robots: 3\ncolour: red", ["unknown", "colour"]),
    ("robots: 3", "robots: !!python/object:os.system ls", ["not valid YAML"]),
]


@pytest.mark.parametrize(("old", "new", "words"), BAD, ids=[b[1][:40] for b in BAD])
def test_a_bad_field_is_named_with_its_line(tmp_path, old, new, words):
    assert old in GOOD
    path = _write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(ScenarioFileError) as caught:
        load_scenario(path)
    message = str(caught.value)
    assert str(path) in message
    for word in words:
        assert word in message, (word, message)
    # Nothing half-built: the env refuses the file the same way.
    with pytest.raises(ValueError):
        formation_env.parallel_env(str(path))


@pytest.mark.parametrize("word", ["star", "chain", None])
def test_a_graph_by_name(tmp_path, word):
    from formation_env.scenarios.reference import InteractionGraph

    text = (
        "robots: 5\npath:\n  speed: 0.3\n  segments:\n"
        "    - straight: {length: 5.0}\nshapes:\n  w: {family: wedge}\n"
    )
    if word is not None:
        text += f"graph: {word}\n"
    graph = load_scenario(_write(tmp_path, text)).graph
    assert graph == getattr(InteractionGraph, word or "star")(5)


def test_missing_empty_and_non_mapping_files(tmp_path):
    with pytest.raises(ScenarioFileError, match="cannot read"):
        load_scenario(tmp_path / "none.yaml")
    with pytest.raises(ScenarioFileError, match="empty"):
        load_scenario(_write(tmp_path, ""))
    with pytest.raises(ScenarioFileError, match="mapping"):
        load_scenario(_write(tmp_path, "- 1\n- 2\n"))
    with pytest.raises(ScenarioFileError, match="missing the key"):
        load_scenario(_write(tmp_path, "robots: 3\n"))


def test_a_file_beyond_the_limits_is_refused_or_fitted(tmp_path):
    fast = GOOD.replace("a: {family: wedge}", "a: {family: wedge, spacing: 4.0}")
    with pytest.raises(ValueError, match=r"\(22\)"):
        load_scenario(_write(tmp_path, fast))
    fitted = load_scenario(_write(tmp_path, fast + "fit_to_limits: true\n"))
    assert fitted.fitted[1] < 1.0


def test_scenario_check_counts_the_steps_that_run_takes(tmp_path, capsys):
    assert main(["scenario", "check", "paper"]) == 0
    checked = capsys.readouterr().out
    env = formation_env.parallel_env("paper")
    env.reset(seed=0)
    steps = 0
    while env.agents:
        env.step({a: np.zeros(2, np.float32) for a in env.agents})
        steps += 1
    assert steps == 705
    assert f"{steps} steps of 0.1 s" in checked, checked


def test_fit_to_limits_says_it_cannot_fix_a_leader_beyond_the_limits(tmp_path):
    fast = (
        "robots: 3\npath:\n  speed: 0.7\n  segments:\n    - straight: {length: 10}\n"
        "shapes:\n  a: {family: wedge}\nfit_to_limits: true\n"
    )
    with pytest.raises(ValueError) as error:
        load_scenario(_write(tmp_path, fast))
    message = str(error.value)
    assert "fit_to_limits fits a formation to its leader's path" in message, message
    assert "cannot fix the path itself" in message
    assert "robot R1's reference v_r = 0.7000" in message
    assert "v_max = 0.6 m/s" in message


def test_scenario_command_checks_and_draws(tmp_path, capsys):
    good = _write(tmp_path, GOOD)
    assert main(["scenario", "check", str(good)]) == 0
    assert "OK" in capsys.readouterr().out
    bad = tmp_path / "bad.yaml"
    bad.write_text(GOOD.replace("robots: 3", "robots: 1"))
    assert main(["scenario", "check", str(bad)]) == 2
    assert "robots" in capsys.readouterr().out
    pytest.importorskip("matplotlib")
    out = tmp_path / "figs"
    assert main(["scenario", "show", "fig1", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        ".formation-output.json",  # marks the folder as formation scenario show's
        "formation.png",
        "limits.png",
        "paths.png",
    ]
