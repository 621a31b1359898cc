"""The named layouts (``formation_env.sim.layout``): each row once, read by name.

The state block, the reference columns and the info block each have one
name per block; these tests hold the names to cover their arrays exactly
once, the compiled kernels and the env's info dicts to what the names say
(which also catches a stale numba cache after the layout changed), and the
readers to use the names rather than row numbers.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import numpy as np
import pytest

import formation_env as fe
from formation_env.batch import BatchedFormationEnv
from formation_env.follower import FollowerVectorEnv
from formation_env.sim import kernels, layout

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "formation_env"
READERS = (
    "batch.py",
    "env.py",
    "follower.py",
    "sim/kernels.py",
    "sim/reference_store.py",
    "sim/simulator.py",
    "sim/stages.py",
)
"""The modules that read the state block, the reference rows or the info block."""


def _rows(block: slice | int) -> list[int]:
    if isinstance(block, int):
        return [block]
    return list(range(block.start, block.stop))


def test_the_state_blocks_cover_every_row_once():
    rows = [row for block in layout.STATE_BLOCKS.values() for row in _rows(block)]
    assert rows == list(range(layout.STATE_SIZE))  # in order, no gap, no overlap
    assert layout.STATE_SIZE_NO_FORMATION == layout.STATE_SIZE - 4
    assert _rows(layout.STATE_FORMATION) == rows[layout.STATE_SIZE_NO_FORMATION :]
    sizes = {name: len(_rows(block)) for name, block in layout.STATE_BLOCKS.items()}
    assert sizes == {
        "pose": 3,
        "action": 2,
        "rows": layout.ROW_SIZE,
        "desired": 3,
        "observation": layout.OBS_SIZE,
        "cost": 1,
        "formation": 4,
    }


def test_every_state_name_is_a_listed_block():
    names = {
        name: value
        for name, value in vars(layout).items()
        if name.startswith("STATE_") and isinstance(value, (int, slice))
    }
    blocks = {name for name in names if not name.startswith("STATE_SIZE")}
    listed = [_rows(block) for block in layout.STATE_BLOCKS.values()]
    for name in blocks:
        assert _rows(names[name]) in listed, name
    assert len(blocks) == len(layout.STATE_BLOCKS)


def test_the_side_column_is_in_the_tables_only():
    assert "side" not in layout.ROW_FIELDS
    assert layout.TABLE_FIELDS[: layout.ROW_SIZE] == layout.ROW_FIELDS
    assert len(_rows(layout.STATE_ROWS)) == layout.ROW_SIZE
    env = fe.parallel_env("fig1")  # SSOC followers: a side not 0
    env.reset(seed=0)
    sim = env.unwrapped.sim
    assert sim.state.shape[0] == layout.STATE_SIZE
    assert sim.current_rows.shape[-1] == layout.ROW_SIZE
    side = sim.row("side")  # still there, read from the tables
    expected = sim.table.side[sim.table_index, sim.step_index]
    np.testing.assert_array_equal(side, expected)
    assert np.any(side != 0)


def test_the_reference_columns_are_named_after_their_fields():
    for name, column in layout.COLUMN.items():
        assert getattr(layout, f"REF_{name.upper()}") == column
    assert sorted(layout.COLUMN.values()) == list(range(len(layout.TABLE_FIELDS)))
    named = [
        layout.TABLE_FIELDS[k]
        for part in (layout.REF_POSE, layout.REF_VELOCITY, layout.REF_FORMATION)
        for k in _rows(part)
    ]
    assert named == list(layout.ROW_FIELDS)  # the three blocks cover the rows
    for name, column in enumerate(layout.OBSERVATION_FIELDS):
        assert getattr(layout, f"OBS_{column.upper()}") == name


def test_the_info_block_covers_its_columns_once_and_no_state_row_twice():
    columns = [c for field in layout.INFO_FIELDS for c in _rows(field.columns)]
    assert columns == list(range(layout.INFO_SIZE)) and layout.INFO_SIZE == 19
    rows = [row for field in layout.INFO_FIELDS for row in field.rows]
    assert rows == layout.INFO_ROWS.tolist()
    assert len(set(rows)) == len(rows)  # no two names share a row
    assert all(0 <= row < layout.STATE_SIZE for row in rows)
    for field in layout.INFO_FIELDS:
        assert len(field.rows) == len(_rows(field.columns)), field.key
    assert len(set(layout.INFO_KEYS)) == len(layout.INFO_KEYS)


def _documented_infos() -> dict[str, tuple[int, ...]]:
    """The info keys and shapes that docs/env.md lists, up to ``clipped``."""
    text = (ROOT / "docs" / "env.md").read_text()
    paragraph = text.split("Infos per agent", 1)[1].split("):", 1)[1]
    paragraph = paragraph.split("`clipped`", 1)[0]
    entries = re.findall(r"`(\w+)(?: \((\d+)\))?`", paragraph)
    return {key: (int(size),) if size else () for key, size in entries}


def test_the_info_dict_built_from_the_layout_has_the_documented_keys_and_shapes():
    env = fe.parallel_env("paper")
    _, infos = env.reset(seed=0)
    for info in infos.values():
        assert list(info) == [*layout.INFO_KEYS, "clipped"]
        built = {key: np.shape(value) for key, value in info.items()}
        assert built == {**_documented_infos(), "clipped": ()}
        for key, value in info.items():
            if built[key] == ():
                assert type(value) is (bool if key == "clipped" else float), key


def test_the_env_info_builder_is_info_dict_and_clipped():
    # AgentInfos spells out the keys of INFO_FIELDS for speed: it must build
    # what the generic info_dict builds, in its order, then `clipped`; on a
    # contiguous block (a step's) and on a strided one (a reset's).
    rng = np.random.default_rng(0)
    state = rng.normal(size=(layout.STATE_SIZE, 1, 4))
    step_block = rng.normal(size=(3, layout.INFO_SIZE))
    for block in (step_block, layout.info_block(state[:, 0, 1:])):
        agents = ["robot_2", "robot_3", "robot_4"]
        flags = [True, False, True]
        infos = layout.AgentInfos(3)(block, agents, flags)
        assert list(infos) == agents
        for row, agent, flag in zip(block, agents, flags, strict=True):
            expected = {**layout.info_dict(row), "clipped": flag}
            info = infos[agent]
            assert list(info) == list(expected) == [*layout.INFO_KEYS, "clipped"]
            for key, value in expected.items():
                assert type(info[key]) is type(value), key
                np.testing.assert_array_equal(info[key], value)
                if isinstance(value, np.ndarray):
                    assert np.shares_memory(info[key], block), key  # views
    with pytest.raises(ValueError):
        layout.AgentInfos(2)(rng.normal(size=(3, layout.INFO_SIZE)), agents, flags)


def test_the_vector_infos_are_the_layout_as_arrays():
    env = FollowerVectorEnv(3, "paper")
    _, infos = env.reset(seed=0)
    documented = _documented_infos()
    for key in layout.INFO_KEYS:
        assert infos[key].shape == (3, *documented[key]), key


def test_the_env_infos_are_the_simulators_named_values():
    env = fe.parallel_env("random", n_robots=4)
    env.reset(seed=2)
    rng = np.random.default_rng(0)
    for _ in range(5):
        actions = {a: rng.uniform(-0.5, 0.5, 2) for a in env.agents}
        _, _, _, _, infos = env.step(actions)
    sim = env.unwrapped.sim
    actual, desired = sim.formation()
    observation = sim.tracking.observation[0]
    for agent, info in infos.items():
        j = int(agent.rpartition("_")[2]) - 1
        np.testing.assert_array_equal(info["desired_pose"], sim.tracking.desired[0, j])
        np.testing.assert_array_equal(info["reference_pose"], sim.row("pose")[0, j])
        np.testing.assert_array_equal(info["formation"], actual[0, j])
        np.testing.assert_array_equal(info["formation_desired"], desired[0, j])
        np.testing.assert_array_equal(info["action_applied"], sim.applied()[0, j])
        assert info["cost"] == sim.cost[0, j]
        assert info["v_r"] == observation[j, layout.OBS_V_R]
        assert info["omega_r"] == observation[j, layout.OBS_OMEGA_R]


def test_the_compiled_kernel_copies_the_rows_the_layout_names():
    """Each state row holds its own number: the outputs say which row went where."""
    batch, n = 2, 3
    state = np.empty((layout.STATE_SIZE, batch, n))
    state[...] = np.arange(layout.STATE_SIZE)[:, None, None]
    state += 1000.0 * np.arange(n)[None, None, :]  # and the robot's
    agent_rows = np.array([1, 2], dtype=np.intp)
    info = np.zeros((batch, 2, layout.INFO_SIZE))
    observation = np.zeros((batch, 2, layout.OBS_SIZE), dtype=np.float32)
    reward = np.zeros((batch, 2))
    kernels.agent_outputs(
        state,
        np.zeros((batch, n), dtype=bool),
        np.zeros((batch, 2), dtype=bool),
        agent_rows,
        1.0,
        np.inf,
        np.zeros(batch, dtype=np.intp),
        np.full(batch, 10, dtype=np.intp),
        observation,
        reward,
        np.zeros((batch, 2), dtype=bool),
        np.zeros(batch, dtype=bool),
        info,
    )
    robot = 1000.0 * agent_rows[None, :, None]
    np.testing.assert_array_equal(
        info - robot, np.broadcast_to(layout.INFO_ROWS, info.shape)
    )
    observed = np.arange(layout.STATE_SIZE)[layout.STATE_OBSERVATION]
    np.testing.assert_array_equal(
        observation - robot.astype(np.float32),
        np.broadcast_to(observed, observation.shape),
    )
    cost = layout.STATE_COST + 1000.0 * agent_rows
    np.testing.assert_array_equal(reward, -np.broadcast_to(cost, reward.shape))


def test_the_fused_step_writes_the_named_blocks():
    """The compiled step and the Python views of the simulator agree by name."""
    env = BatchedFormationEnv(2, "paper", with_formation=True)
    env.reset(seed=4)
    env.step(np.full((2, env.n_agents, 2), 0.2))
    sim = env.sim
    state = sim.state
    np.testing.assert_array_equal(
        state[layout.STATE_POSE].transpose(1, 2, 0), sim.poses
    )
    np.testing.assert_array_equal(state[layout.STATE_COST], sim.tracking.cost)
    rows = sim.store.rows(sim.table_index, sim.step_index)
    np.testing.assert_array_equal(state[layout.STATE_ROWS], rows)
    np.testing.assert_array_equal(
        sim.graph, sim.store.graph[sim.table_index].transpose(1, 0, 2)
    )
    with pytest.raises(ValueError):
        sim.graph[0, 0, 0] = 1  # read only


LAYOUT_ARRAYS = re.compile(r"state|info|row|observation|noise|previous|params")
"""What the arrays that carry a layout are called (poses and shapes are not)."""


def _literal(node: ast.AST | None) -> bool:
    return isinstance(node, ast.Constant) and type(node.value) is int


def _row_numbers(source: str) -> list[int]:
    """Lines that index a layout by number: ``state[18 + c]``, ``info[:, 16:19]``."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.Subscript):
            continue
        array = ast.get_source_segment(source, node.value) or ""
        if not LAYOUT_ARRAYS.search(array) or array.endswith(".shape"):
            continue
        index = node.slice
        for part in index.elts if isinstance(index, ast.Tuple) else [index]:
            numbered = (
                isinstance(part, ast.Slice)
                and (_literal(part.lower) or _literal(part.upper))
            ) or (
                isinstance(part, ast.BinOp)
                and (_literal(part.left) or _literal(part.right))
            )
            if numbered:
                found.append(node.lineno)
    return found


@pytest.mark.parametrize("module", READERS)
def test_the_readers_index_the_layouts_by_name(module):
    source = (PACKAGE / module).read_text()
    lines = source.splitlines()
    bad = [f"{module}:{k}: {lines[k - 1].strip()}" for k in _row_numbers(source)]
    assert not bad, "\n".join(bad)


def test_the_row_number_check_finds_the_old_forms():
    old = (
        "value = state[18 + c, b, j]\n"
        "scalars = info[:, 16:19]\n"
        "act = self._noise.rows(step)[3:]\n"
        "xy = poses[..., :2]\n"
        "n = self._state.shape[1:]\n"
    )
    assert _row_numbers(old) == [1, 2, 3]
