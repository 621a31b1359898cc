"""No module reads another object's private attributes; the public faces instead.

``FormationEnv.max_cycles`` set ``batch._config``, ``FollowerVectorEnv`` read
``FormationEnv._extras`` and ``_report_*``, and the episode optimum read
``FormationSimulator._graph``; they use ``BatchedFormationEnv.max_cycles``,
``FormationEnv.extra_info_keys`` and ``FormationSimulator.graph`` now.
"""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

import formation_env as fe
from formation_env.batch import BatchedFormationEnv
from formation_env.follower import FollowerVectorEnv
from formation_env.sim.layout import INFO_KEYS

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("formation_env", "baselines", "agents")

NOT_OURS = {
    "parser._actions",
    "parser._option_string_actions",
    "argparse._SubParsersAction",
    "table._replace",
    "dispatcher._cache",
    "super()._get_constructor_parameters",
}
"""The standard library's (argparse) and NamedTuple's own underscored names, the
numba dispatcher's cache (``formation_env.compiled`` sets it as the
dispatcher's own ``enable_caching`` does: numba has no public face for a
cache class), and stable-baselines3's policy hook
``_get_constructor_parameters``, which a policy subclass extends through
``super()`` as SB3's own policies do."""
SAME_MODULE = {
    ("formation_env/scenarios/path.py", "self.turn_rate._piece_of"),
    ("formation_env/scenarios/path.py", "self.turn_rate._integral_on"),
    ("formation_env/scenarios/reference.py", "graph._pairs"),
    ("formation_env/scenarios/reference.py", "graph._ssoc"),
}
"""A module's helpers reading its own classes' private names."""
PENDING = {
    ("formation_env/sim/prefetch.py", "scenario._tables"),  # Scenario's table cache
    ("agents/checkpoints.py", "formation._formation_seeds"),
    ("agents/checkpoints.py", "residual._obs"),
}
"""Reads of another module's private names that wait for a public face (in
files other work owns: ``scenario.py``, ``agents/``)."""


def private_reads() -> list[tuple[str, int, str]]:
    """Every ``x._name`` of the packages where ``x`` is not ``self`` or ``cls``."""
    found = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            source = path.read_text()
            for node in ast.walk(ast.parse(source)):
                if (
                    isinstance(node, ast.Attribute)
                    and node.attr.startswith("_")
                    and not node.attr.startswith("__")
                    and not (
                        isinstance(node.value, ast.Name)
                        and node.value.id in ("self", "cls")
                    )
                ):
                    text = ast.get_source_segment(source, node) or node.attr
                    name = path.relative_to(ROOT).as_posix()
                    found.append((name, node.lineno, text))
    return found


def test_no_module_reads_another_objects_private_attributes():
    known = SAME_MODULE | PENDING
    bad = [
        f"{name}:{line}: {text}"
        for name, line, text in private_reads()
        if text not in NOT_OURS and (name, text) not in known
    ]
    assert not bad, "\n".join(bad)


def test_max_cycles_is_set_through_the_batched_env():
    env = fe.parallel_env("paper")
    env.reset(seed=0)
    env.max_cycles = 7
    assert env.max_cycles == env.batch.max_cycles == 7
    env.reset(seed=0)
    steps = 0
    while env.agents:
        env.step({a: np.zeros(2) for a in env.agents})
        steps += 1
    assert steps == 7
    with pytest.raises(ValueError, match="max_cycles"):
        env.batch.max_cycles = 0
    assert env.max_cycles == 7  # a refused value changes nothing


def test_a_batched_env_applies_max_cycles_from_the_next_episode():
    batch = BatchedFormationEnv(2, "paper")
    batch.reset(seed=0)
    batch.max_cycles = 3
    for _ in range(2):
        out = batch.step(np.zeros((2, batch.n_agents, 2)))
    assert not out.truncated.any()  # the episodes under way keep their length
    batch.reset(seed=0)
    for _ in range(3):
        out = batch.step(np.zeros((2, batch.n_agents, 2)))
    assert out.truncated.all()


@pytest.mark.parametrize(
    ("scenario", "options", "extra"),
    [
        ("paper", {}, ()),
        ("straight", {"safety_radius": 0.2}, ("robot_distance", "contact")),
        (
            "paper",
            {"safety_radius": 0.2, "avoidance": True},
            ("robot_distance", "contact", "obstacle_distance", "avoiding"),
        ),
        ("circle", {"avoidance": True}, ("avoiding",)),
    ],
)
def test_the_extra_info_keys_are_the_ones_the_infos_hold(scenario, options, extra):
    env = fe.parallel_env(scenario, **options)
    _, infos = env.reset(seed=0)
    assert env.extra_info_keys == extra
    for info in infos.values():
        assert tuple(info) == (*INFO_KEYS, "clipped", *extra)
    vector = FollowerVectorEnv(2, scenario, **options)
    _, vector_infos = vector.reset(seed=0)
    keys = tuple(key for key in vector_infos if not key.startswith("_"))
    assert keys == (*INFO_KEYS, "clipped", *extra)
