"""``formation standing``: where each learned agent leads, derived from the metrics.

The derivation on a small hand-made pair of metrics files (medians and
wins worked by hand), the ``train.json`` round trip (every other key and
the formatting kept), the page's block replaced between its markers, and
bad or missing metrics refused with one line and nothing written.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import shlex
from pathlib import Path

import pytest

from formation_env.cli import main
from formation_env.evaluation.standing import (
    MetricsError,
    check_agent,
    load_metrics,
    standing,
    write_standing,
)
from formation_env.storage.output_folder import (
    DirectoryBusyError,
    folder_lock,
    write_marker,
)

SEEDS = [10, 11, 12, 13, 14]

PAPER_J = {"L": 1.0, "rhlf": 2.0, "rhlf-rh": 0.8, "kanayama": 0.9}
RANDOM_J = {
    "L": [1.0, 2.0, 3.0, 4.0, 5.0],
    # ratios 0.5, 2, 0.5, 2, 0.5: median 0.5, below 1 on 3 seeds
    "rhlf": [2.0, 1.0, 6.0, 2.0, 10.0],
    # ratios 2 on every seed: median 2, below on none
    "rhlf-rh": [0.5, 1.0, 1.5, 2.0, 2.5],
    # ratios 0.25, 0.5, 0.75, 1, 1.25: median 0.75, below on 3 (1 is not below)
    "kanayama": [4.0, 4.0, 4.0, 4.0, 4.0],
}
RMS = {"L": [0.1, 0.2, 0.3, 0.4, 0.5], "rhlf": [0.5] * 5, "rhlf-rh": [0.1] * 5}
"""RMS errors of the total rows; kanayama's rows have none."""


def rows(scenario: str) -> list[dict]:
    """Rows as ``formation compare`` writes them: per follower, then the total."""
    out = []
    for policy in PAPER_J:
        for k, seed in enumerate([0] if scenario == "paper" else SEEDS):
            j = PAPER_J[policy] if scenario == "paper" else RANDOM_J[policy][k]
            head = {"policy": policy, "scenario": scenario, "seed": seed}
            out.append({**head, "robot": "robot_2", "J": 100.0, "effort": 0.0})
            total = {**head, "robot": "total", "J": j, "effort": 10.0 + k}
            if policy in RMS:
                total["rms_position_error"] = (
                    0.2 if scenario == "paper" else RMS[policy][k]
                )
            if policy == "rhlf-rh":
                total["effort"] = 1.0
            out.append(total)
    return out


def write_metrics(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for scenario in ("paper", "random"):
        text = json.dumps(rows(scenario), indent=1) + "\n"
        (folder / f"{scenario}_metrics.json").write_text(text)
    return folder


RECORD = {
    "command": "formation train --kind ppo --seed 0 --out agent",
    "seed": 0,
    "config": {"hidden": [32, 32], "lr": 0.0003},
    "validation": {"curve": [{"stage": "bc", "ratio": 1.068834}]},
}


def make_agent(folder: Path) -> str:
    """A trained agent's folder: marked by formation train; its train.json text."""
    folder.mkdir(parents=True)
    write_marker(folder, "formation train")
    text = json.dumps(RECORD, indent=2)  # as the trainers write it
    (folder / "train.json").write_text(text)
    return text


def call(argv: list[str]) -> tuple[int, str, str]:
    """``formation ARGV`` in this process: exit code, stdout, stderr."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            code = main(argv)
        except SystemExit as stop:
            code = int(stop.code or 0)
    return code, out.getvalue(), err.getvalue()


# ------------------------------------------------------------ derivation


def test_the_standing_is_the_hand_worked_medians_and_wins(tmp_path):
    paper, held_out = load_metrics(write_metrics(tmp_path / "m"))
    record = standing(paper, held_out, ["L"])["L"]
    against = record["against"]
    assert list(against) == ["rhlf", "rhlf-rh", "kanayama"]  # nmpc is not there
    assert record["not_compared"] == ["nmpc"]
    assert record["held_out_seeds"] == "random 10 ... 14 (5)"

    rhlf = against["rhlf"]
    assert rhlf["J_paper"] == {"agent": 1.0, "classical": 2.0, "lower": "agent"}
    assert rhlf["held_out"] == {"median_ratio": 0.5, "below": 3, "seeds": 5}
    assert rhlf["standing"] == "leads"
    # lower on paper, but a median of 2 over the held-out seeds
    assert against["rhlf-rh"]["J_paper"]["lower"] == "classical"
    assert against["rhlf-rh"]["held_out"] == {
        "median_ratio": 2.0,
        "below": 0,
        "seeds": 5,
    }
    assert against["rhlf-rh"]["standing"] == "does not lead"
    # a median below 1 (0.75, 3 wins: a ratio of exactly 1 is no win) but a
    # higher J on paper: does not lead
    kanayama = against["kanayama"]
    assert kanayama["held_out"] == {"median_ratio": 0.75, "below": 3, "seeds": 5}
    assert kanayama["J_paper"]["lower"] == "classical"
    assert kanayama["standing"] == "does not lead"
    assert record["leads"] == ["rhlf"]
    assert record["does_not_lead"] == ["rhlf-rh", "kanayama"]

    # the side metrics: RMS where the rows have it, effort everywhere
    rms = rhlf["rms_position_error_after_20s"]
    assert rms["paper"] == {"agent": 0.2, "classical": 0.2, "lower": "equal"}
    assert rms["held_out_mean"] == {"agent": 0.3, "classical": 0.5, "lower": "agent"}
    effort = against["rhlf-rh"]["effort"]
    assert effort["held_out_mean"] == {
        "agent": 12.0,
        "classical": 1.0,
        "lower": "classical",
    }
    assert "rms_position_error_after_20s" not in kanayama  # its rows have none
    assert record["summary"].startswith(
        "L leads rhlf: J on paper 1.000 against 2.000, median J / J_c 0.500, "
        "below 1 on 3 of 5 held-out seeds. L does not lead rhlf-rh"
    )


def test_only_the_seeds_both_ran_count(tmp_path):
    paper, held_out = load_metrics(write_metrics(tmp_path / "m"))
    held_out = [r for r in held_out if not (r["policy"] == "rhlf" and r["seed"] == 14)]
    rhlf = standing(paper, held_out, ["L"])["L"]["against"]["rhlf"]
    # ratios 0.5, 2, 0.5, 2: median 1.25, below on 2 of 4
    assert rhlf["held_out"] == {"median_ratio": 1.25, "below": 2, "seeds": 4}
    assert rhlf["standing"] == "does not lead"


def test_a_learned_policy_missing_from_the_metrics_is_refused(tmp_path):
    paper, held_out = load_metrics(write_metrics(tmp_path / "m"))
    with pytest.raises(MetricsError, match="no rows of 'ppo'.*--policy ppo"):
        standing(paper, held_out, ["ppo"])
    with pytest.raises(MetricsError, match="none of the classical controllers"):
        standing(paper, held_out, ["L"], classical=["nmpc"])


# ------------------------------------------------------------ train.json


def test_train_json_gets_the_standing_and_keeps_every_other_key(tmp_path):
    agent = tmp_path / "agent"
    original = make_agent(agent)
    write_standing(agent, {"leads": ["rhlf"]})
    text = (agent / "train.json").read_text()
    record = json.loads(text)
    assert list(record) == [*RECORD, "standing"]
    assert record["standing"] == {"leads": ["rhlf"]}
    del record["standing"]
    assert json.dumps(record, indent=2) == original  # the same bytes otherwise
    # written again: replaced where it is, nothing else moves
    (agent / "train.json").write_text(
        json.dumps({"standing": {"old": 1}, **RECORD}, indent=2)
    )
    write_standing(agent, {"leads": []})
    record = json.loads((agent / "train.json").read_text())
    assert list(record) == ["standing", *RECORD]
    assert record["standing"] == {"leads": []}
    assert sorted(p.name for p in agent.iterdir()) == [
        ".formation-output.json",
        "train.json",
    ]


def test_only_a_training_runs_folder_gets_a_standing(tmp_path):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "train.json").write_text("{}")
    with pytest.raises(MetricsError, match="not marked as a training run's folder"):
        write_standing(mine, {})
    compared = tmp_path / "compared"
    compared.mkdir()
    write_marker(compared, "formation compare", [])
    with pytest.raises(MetricsError, match="an output of formation compare"):
        check_agent(compared)
    agent = tmp_path / "agent"
    make_agent(agent)
    (agent / "train.json").write_text("[1, 2]")
    with pytest.raises(MetricsError, match="is not a JSON object"):
        write_standing(agent, {})
    assert (agent / "train.json").read_text() == "[1, 2]"


def test_an_agent_being_trained_is_not_written(tmp_path):
    agent = tmp_path / "agent"
    original = make_agent(agent)
    with folder_lock(agent, "formation train"):
        with pytest.raises(DirectoryBusyError, match="in use by another command"):
            write_standing(agent, {"leads": []})
    assert (agent / "train.json").read_text() == original


# ------------------------------------------------------------ the command

PAGE = """# A page

Before the block.

<!-- standing:start -->
hand-typed: where it leads
<!-- standing:end -->

After the block.
"""


def test_the_command_fills_the_block_and_the_train_json(tmp_path):
    metrics = write_metrics(tmp_path / "m")
    agent = tmp_path / "agent"
    make_agent(agent)
    page = tmp_path / "page.md"
    page.write_text(PAGE)
    argv = [
        "standing",
        "--metrics",
        str(metrics),
        "--agents",
        f"L={agent}",
        "--readme",
        str(page),
    ]
    code, out, err = call(argv)
    assert code == 0, err
    text = page.read_text()
    before, block = text.split("<!-- standing:start -->\n")
    block, after = block.split("<!-- standing:end -->")
    assert before == "# A page\n\nBefore the block.\n\n"
    assert after == "\n\nAfter the block.\n"
    assert "hand-typed" not in block
    assert block.startswith(f"Generated by `formation {shlex.join(argv)}` from ")
    assert "| `rhlf` | **1.000** / 2.000 | 0.500 (3) |" in block
    assert "Where it leads: `rhlf`. Where it does not: `rhlf-rh`:" in block
    assert block.split("\n\n", 1)[1] in out  # the same markdown, printed

    entry = json.loads((agent / "train.json").read_text())["standing"]
    assert entry["leads"] == ["rhlf"]
    source = entry["source"]
    paper = metrics / "paper_metrics.json"
    assert source["paper_metrics"] == paper.as_posix()
    assert source["sha256"]["paper_metrics.json"] == (
        hashlib.sha256(paper.read_bytes()).hexdigest()
    )
    assert source["command"] == f"formation {shlex.join(argv)}"
    assert source["compare_command"] is None  # no command.json, no page says

    # run again: the same block, the same train.json
    first = (page.read_text(), (agent / "train.json").read_text())
    assert call(argv)[0] == 0
    assert (page.read_text(), (agent / "train.json").read_text()) == first


def test_the_compare_command_is_taken_from_command_json_or_the_page(tmp_path):
    metrics = write_metrics(tmp_path / "m")
    page = tmp_path / "page.md"
    made = f"formation compare --policy rhlf L --out {metrics} --readme {page}"
    page.write_text(
        PAGE + f"\n<!-- comparison:start -->\nGenerated by `{made}`.\n"
        "<!-- comparison:end -->\n"
    )
    agent = tmp_path / "agent"
    make_agent(agent)
    argv = ["standing", "--metrics", str(metrics), "--agents", f"L={agent}"]
    assert call([*argv, "--readme", str(page)])[0] == 0
    entry = json.loads((agent / "train.json").read_text())["standing"]
    assert entry["source"]["compare_command"] == made
    assert f"(written by `{made}`)" in page.read_text()
    (metrics / "command.json").write_text('{"command": "formation compare --x"}')
    assert call(argv)[0] == 0
    entry = json.loads((agent / "train.json").read_text())["standing"]
    assert entry["source"]["compare_command"] == "formation compare --x"


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda m: (m / "random_metrics.json").unlink(), "does not exist"),
        (lambda m: (m / "paper_metrics.json").write_text("{"), "not valid JSON"),
        (lambda m: (m / "paper_metrics.json").write_text("{}"), "non-empty list"),
        (
            lambda m: (m / "paper_metrics.json").write_text('[{"policy": "L"}]'),
            "row 0 has no str 'robot'",
        ),
        (
            lambda m: (m / "random_metrics.json").write_text(
                json.dumps([{"policy": "L", "robot": "total", "seed": 1, "J": None}])
            ),
            "row 0 has no finite 'J'",
        ),
        (
            lambda m: (m / "random_metrics.json").write_bytes(
                (m / "paper_metrics.json").read_bytes()
            ),
            "of scenario 'paper', not 'random'",
        ),
        (
            lambda m: (m / "paper_metrics.json").write_text(
                json.dumps(rows("paper") + rows("paper")[-1:])
            ),
            "a second total row of kanayama on seed 0",
        ),
    ],
)
def test_bad_metrics_are_refused_and_nothing_is_written(tmp_path, damage, message):
    metrics = write_metrics(tmp_path / "m")
    damage(metrics)
    agent = tmp_path / "agent"
    original = make_agent(agent)
    page = tmp_path / "page.md"
    page.write_text(PAGE)
    code, out, err = call(
        [
            "standing",
            "--metrics",
            str(metrics),
            "--agents",
            f"L={agent}",
            "--readme",
            str(page),
        ]
    )
    assert code == 2 and "Traceback" not in err
    line = err.strip().splitlines()[-1]
    assert line.startswith("formation standing: error: --metrics: "), err
    assert message in line
    assert (agent / "train.json").read_text() == original
    assert page.read_text() == PAGE
    assert sorted(p.name for p in agent.iterdir()) == [
        ".formation-output.json",
        "train.json",
    ]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--metrics", "no/such/folder"], "is not a folder"),
        (["--agents", "nobody=x"], "--agents nobody=x: x is not a folder"),
        (["--agents", "=x"], "expected NAME=DIR"),
        (["--agents", "rhlf=x"], "rhlf is a classical controller"),
        (["--agents", "ppo"], "no rows of 'ppo'"),
        (["--readme", "README.md"], "has no '<!-- standing:start -->'"),
    ],
)
def test_bad_arguments_are_one_line(tmp_path, monkeypatch, argv, message):
    write_metrics(tmp_path / "m")
    (tmp_path / "README.md").write_text("# no block\n")
    monkeypatch.chdir(tmp_path)
    code, _, err = call(["standing", "--metrics", "m", *argv])
    assert code == 2 and "Traceback" not in err
    assert message in err.strip().splitlines()[-1], err


def test_after_formation_compare_the_standing_names_its_command(tmp_path):
    out = tmp_path / "cmp"
    compare = ["compare", "--policy", "rhlf", "gain-schedule"]
    compare += ["--seeds", "2", "--out", str(out), "--no-progress"]
    code, _, err = call(compare)
    assert code == 0, err
    assert json.loads((out / "command.json").read_text()) == {
        "command": f"formation {shlex.join(compare)}"
    }
    code, printed, err = call(["standing", "--metrics", str(out)])
    assert code == 0, err
    assert "wrote:" not in printed  # no --agents, no --readme: nothing written
    paper, held_out = load_metrics(out)
    record = standing(paper, held_out, ["gain-schedule"])["gain-schedule"]
    assert list(record["against"]) == ["rhlf"]
    assert record["held_out_seeds"] == "random 1000000000 ... 1000000001 (2)"
    j = {r["policy"]: r["J"] for r in paper if r["robot"] == "total"}
    assert record["against"]["rhlf"]["J_paper"]["agent"] == round(j["gain-schedule"], 6)
    assert "#### `gain-schedule`" in printed


def test_an_agent_in_training_is_refused_by_the_command(tmp_path):
    metrics = write_metrics(tmp_path / "m")
    agent = tmp_path / "agent"
    original = make_agent(agent)
    with folder_lock(agent, "formation train"):
        code, _, err = call(
            ["standing", "--metrics", str(metrics), "--agents", f"L={agent}"]
        )
    assert code == 2
    line = err.strip().splitlines()[-1]
    assert line.startswith(f"formation standing: error: --agents L: {agent.resolve()}")
    assert line.endswith(
        "is in use by another command (formation train, pid "
        f"{__import__('os').getpid()}); wait for it to end"
    )
    assert (agent / "train.json").read_text() == original


# ------------------------------------------------- the shipped page and agents

ROOT = Path(__file__).resolve().parent.parent
RERUN = (
    "formation standing --metrics docs/comparison --agents "
    "ppo ppo-residual gain-schedule nmpc-distill --readme docs/comparison.md"
)


def test_the_page_and_the_shipped_agents_hold_the_standing_of_the_metrics():
    from formation_env.agents.kinds import KINDS
    from formation_env.evaluation.standing import markdown_lines

    metrics = ROOT / "docs" / "comparison"
    paper, held_out = load_metrics(metrics)
    records = standing(paper, held_out, list(KINDS))
    page = (ROOT / "docs" / "comparison.md").read_text()
    block = page.split("<!-- standing:start -->\n")[1].split("<!-- standing:end -->")[0]
    body = block.split("\n\n", 1)[1]
    assert body == "\n".join(markdown_lines(records)) + "\n", f"stale: run {RERUN}"
    for kind in KINDS:
        train = json.loads(
            (ROOT / "agents" / "models" / kind / "train.json").read_text()
        )
        entry = dict(train.get("standing", {}))
        source = entry.pop("source", {})
        assert entry == records[kind], f"agents/models/{kind}: stale, run {RERUN}"
        for name in ("paper_metrics.json", "random_metrics.json"):
            digest = hashlib.sha256((metrics / name).read_bytes()).hexdigest()
            assert source["sha256"][name] == digest, f"stale: run {RERUN}"
