"""PettingZoo's own conformance tests over every scenario and the main options."""

from __future__ import annotations

import functools
import types
import warnings

import matplotlib
import numpy as np
import pytest
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
    seed_test,
)
from pettingzoo.utils.conversions import parallel_to_aec

import formation_env

matplotlib.use("Agg")

pytestmark = pytest.mark.filterwarnings(
    # x_e, y_e are unbounded: api_test warns about the infinite Box bounds.
    "ignore:Agent's m.* observation space value is:UserWarning",
    "ignore:The old environment creation API:DeprecationWarning",
)

CONFIGS: dict[str, tuple[str, dict]] = {
    **{name: (name, {}) for name in formation_env.SCENARIOS},
    "paper-ideal": ("paper", {"leader": "ideal"}),
    "paper-agent": ("paper", {"leader": "agent"}),
    "paper-normalized": ("paper", {"normalize_actions": True}),
    "paper-agent-normalized": ("paper", {"leader": "agent", "normalize_actions": True}),
    "straight-2": ("straight", {"n_robots": 2}),
    "straight-6-agent": ("straight", {"n_robots": 6, "leader": "agent"}),
    "circle-6-ideal": (
        "circle",
        {
            "n_robots": 6,
            "shape": "wedge",
            "spacing": 0.8,
            "radius": 5.0,
            "leader": "ideal",
        },
    ),
    "circle-2-normalized": ("circle", {"n_robots": 2, "normalize_actions": True}),
    # The default shapes of 6 robots are too wide for the default circle and
    # s_curve radii (refused by the limit check): narrower ones here.
    "s_curve-6": (
        "s_curve",
        {"n_robots": 6, "shape": "collateral", "spacing": 0.7, "radius": 6.0},
    ),
    "s_curve-2-agent": ("s_curve", {"n_robots": 2, "leader": "agent"}),
    "random-2": ("random", {"n_robots": 2}),
    "random-6-normalized": ("random", {"n_robots": 6, "normalize_actions": True}),
    "straight-sboc-only": ("straight", {"n_robots": 4, "graph": [[1], [1], [2]]}),
    "random-sboc-only": ("random", {"n_robots": 4, "graph": [[1], [2], [1]]}),
}


def parallel_factory(config: str, **extra):
    name, options = CONFIGS[config]
    return functools.partial(formation_env.parallel_env, name, **options, **extra)


def aec_factory(config: str, **extra):
    name, options = CONFIGS[config]
    return functools.partial(formation_env.env, name, **options, **extra)


@pytest.mark.parametrize("config", list(CONFIGS))
def test_parallel_api(config):
    parallel_api_test(parallel_factory(config)(), num_cycles=200)


@pytest.mark.parametrize("config", list(CONFIGS))
def test_parallel_seed(config):
    parallel_seed_test(parallel_factory(config, max_cycles=30), num_cycles=30)


@pytest.mark.parametrize("config", list(CONFIGS))
def test_aec_api(config):
    # max_cycles below num_cycles: the episode ends inside the test.
    api_test(aec_factory(config, max_cycles=40)(), num_cycles=60)


@pytest.mark.parametrize("config", list(CONFIGS))
def test_aec_api_via_parallel_to_aec(config):
    api_test(parallel_to_aec(parallel_factory(config, max_cycles=25)()), num_cycles=30)


@pytest.mark.parametrize("config", ["paper", "random", "circle-6-ideal", "paper-agent"])
def test_aec_seed(config):
    seed_test(aec_factory(config, max_cycles=30), num_cycles=30)


@pytest.mark.parametrize("config", list(CONFIGS))
def test_max_cycles(config):
    module = types.SimpleNamespace(
        parallel_env=parallel_factory(config), env=aec_factory(config)
    )
    max_cycles_test(module)


def test_max_cycles_on_the_package_itself():
    max_cycles_test(formation_env)


@pytest.mark.parametrize("config", ["paper", "random-6-normalized", "s_curve-2-agent"])
def test_render(config):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # matplotlib: "non-interactive backend"
        render_test(aec_factory(config, max_cycles=20))


def test_full_paper_episode_through_both_api_tests():
    """One whole 705-step episode, to the scenario's own end."""
    env = formation_env.parallel_env("paper")
    parallel_api_test(env, num_cycles=1000)
    api_test(formation_env.env("paper"), num_cycles=1000)


def test_registry():
    from pettingzoo.env_registry.registration import make

    env = make(
        "parallel", "formation_env/Formation-v0", scenario="circle", max_cycles=7
    )
    assert isinstance(env, formation_env.FormationEnv)
    observations, _ = env.reset(seed=0)
    assert set(observations) == {"robot_2", "robot_3"}
    steps = 0
    while env.agents:
        env.step({a: np.zeros(2, np.float32) for a in env.agents})
        steps += 1
    assert steps == 7
    aec = make("aec", "formation_env/Formation-v0", scenario="paper")
    aec.reset(seed=0)
    assert aec.agent_selection == "robot_2"
