"""Every error a user can cause at the command line is one line, names the fix, and exits with status 2.

The cases are the table of docs/cli.md ("Errors"), run as written there; docs/cli.md is also checked against each
subcommand's ``--help``.
"""

import argparse
import json
import os
import re
import shlex
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from sb3_pixgoal.cli import build_parser, main

DOCS = Path(__file__).resolve().parent.parent / "docs" / "cli.md"
TINY = '{"net_arch": [32, 32], "features_extractor_kwargs": {"features_dim": 16, "n_filters": [8, 8], "strides": [2, 2]}}'


def error_table() -> list[tuple[str, str, str]]:
    """(problem, command, start of the error line) of each row of docs/cli.md's "Errors" table."""
    section = DOCS.read_text().split("## Errors", 1)[1].split("\n## ", 1)[0]
    rows = []
    for line in section.splitlines():
        cells = [cell.strip() for cell in line.strip().strip("|").split("|")]
        if len(cells) == 3 and cells[1].startswith("`sb3-pixgoal"):
            rows.append((cells[0], cells[1].strip("`"), cells[2].strip("`")))
    return rows


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``runs/pm`` (a finished 20-step point_mass run at 36 px), ``runs/empty``, ``runs/notarun`` (a folder with
    another program's ``checkpoints/``), ``runs/linked`` (whose ``run.lock`` is a symbolic link) and ``runs/junk.zip``
    (a zip that is no model)."""
    root = tmp_path_factory.mktemp("errors")
    run = root / "runs" / "pm"
    flags = ["--env", "PixelGoalPointMass-v0", "--output", str(run), "--timesteps", "20", "--image-size", "36"]
    flags += ["--episode-length", "5", "--learning-starts", "10", "--buffer-size", "100", "--batch-size", "8"]
    flags += ["--checkpoint-freq", "10", "--eval-episodes", "0", "--n-eval", "2", "--log-formats", "csv"]
    flags += ["--policy-kwargs", TINY]
    main(["train", *flags, "--no-progress"])
    (root / "runs" / "empty").mkdir()
    (root / "runs" / "linked").mkdir()
    (root / "runs" / "linked" / "run.lock").symlink_to(root / "runs" / "empty" / "notes.txt")  # dangling
    (root / "runs" / "notarun" / "checkpoints").mkdir(parents=True)
    (root / "runs" / "notarun" / "checkpoints" / "my_other_model.pt").write_bytes(b"not sb3-pixgoal's")
    with zipfile.ZipFile(root / "runs" / "junk.zip", "w") as archive:
        archive.writestr("notes.txt", "a zip, but no model")
    write_misreport_cases(root / "runs")
    return root


def write_misreport_cases(runs: Path) -> None:
    """The inputs of the table's rows on pooling, NaN scores, logs, datasets, stock zips and configs: ``mixed`` (a
    point_mass and a reacher run), ``twosets`` (two seeds of other evaluation sets), ``nan``, ``noupdates``,
    ``cut.npz``, ``stock.zip`` (a stock SB3 TD3) and the configs ``eight.yml``, ``typo.yml`` and ``bad.yml``."""
    import gymnasium as gym
    from stable_baselines3 import TD3

    from sb3_pixgoal.data.datasets import collect_dataset, save_dataset
    from sb3_pixgoal.zoo.config import find_zoo_config

    def write_run(folder: Path, success: list[float], env: str, pairs: str) -> None:
        folder.mkdir(parents=True)
        lines = [dict(success_rate=s, timesteps=200 * (i + 1), n_updates=100 * (i + 1), eval_pairs=pairs)
                 for i, s in enumerate(success)]  # fmt: skip
        (folder / "evaluations.jsonl").write_text("".join(json.dumps(line) + "\n" for line in lines))
        (folder / "args.json").write_text(json.dumps(dict(env=env, run_id="0")))

    write_run(runs / "mixed" / "pm", [0.9] * 3, "PixelGoalPointMass-v0", "aaaa")
    write_run(runs / "mixed" / "re", [0.1] * 3, "PixelGoalReacher-v0", "bbbb")
    write_run(runs / "twosets" / "seed0", [0.5] * 3, "PixelGoalPointMass-v0", "aaaa")
    write_run(runs / "twosets" / "seed1", [0.5] * 3, "PixelGoalPointMass-v0", "cccc")
    write_run(runs / "nan" / "seed0", [0.5, float("nan"), 0.5], "PixelGoalPointMass-v0", "aaaa")
    write_run(runs / "noupdates", [0.5] * 3, "PixelGoalPointMass-v0", "aaaa")
    lines = (runs / "noupdates" / "evaluations.jsonl").read_text().splitlines()
    lines[1] = json.dumps(dict(success_rate=0.5, timesteps=400))
    (runs / "noupdates" / "evaluations.jsonl").write_text("\n".join(lines) + "\n")
    env = gym.make("PixelGoalPointMass-v0", image_size=36, episode_length=5)
    save_dataset(str(runs / "whole.npz"), **collect_dataset(env, 2, progress_bar=False))
    (runs / "cut.npz").write_bytes((runs / "whole.npz").read_bytes()[:1000])
    stock = TD3("MultiInputPolicy", env, buffer_size=100, learning_starts=10, batch_size=8, policy_kwargs=dict(net_arch=[16]))
    stock.learn(12)
    stock.save(runs / "stock.zip")
    shipped = Path(find_zoo_config()).read_text()
    (runs / "eight.yml").write_text(shipped.replace("  batch_size: 128\n", "  batch_size: eight\n", 1))
    (runs / "typo.yml").write_text(shipped.replace("  batch_size: 128\n", "  batch_sise: 128\n", 1))
    (runs / "bad.yml").write_text("PixelGoalReacher-v0:\n  batch_size: [1,\n")


def test_the_table_covers_every_kind_of_error() -> None:
    problems = " ".join(problem for problem, _, _ in error_table())
    for kind in ("missing", "unknown env", "another env", "frame size", "bad flag value", "holds a run"):
        assert kind in problems, f"docs/cli.md's error table has no row for {kind!r}"


@pytest.mark.parametrize(("problem", "command", "expected"), error_table(), ids=[row[0] for row in error_table()])
def test_error_is_one_line(
    problem: str, command: str, expected: str, workdir: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    monkeypatch.chdir(workdir)
    args = shlex.split(command)
    assert args[0] == "sb3-pixgoal"
    with pytest.raises(SystemExit) as exit_info:
        main(args[1:])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert err.startswith(expected), err
    assert not (workdir / "runs" / "new").exists()  # a refused train writes nothing
    assert os.listdir(workdir / "runs" / "notarun") == ["checkpoints"]  # nor deletes what it did not write
    assert os.listdir(workdir / "runs" / "notarun" / "checkpoints") == ["my_other_model.pt"]


def test_console_script_prints_one_line_and_debug_shows_the_traceback(tmp_path: Path) -> None:
    command = [sys.executable, "-m", "sb3_pixgoal", "eval", str(tmp_path / "missing.zip")]
    result = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert result.returncode == 2 and result.stdout == ""
    fix = "give the model .zip that training wrote (e.g. OUTPUT/model.zip)."
    assert result.stderr.strip().splitlines() == [f"sb3-pixgoal eval: error: No file {tmp_path / 'missing.zip'}: {fix}"]
    with pytest.raises(FileNotFoundError, match="No file"):
        main(["--debug", "eval", str(tmp_path / "missing.zip")])


def subcommand_parsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def options(parser: argparse.ArgumentParser) -> set[str]:
    return {flag for action in parser._actions for flag in action.option_strings}


def test_docs_match_each_subcommands_help() -> None:
    text, parsers = DOCS.read_text(), subcommand_parsers()
    # The subcommands that the introduction says take --no-progress are exactly those that do.
    intro = text.split("\n## ", 1)[0]
    sentence = next(s for s in re.split(r"(?<=\.)\s", intro) if "--no-progress" in s and "take" in s)
    documented = {name for name in re.findall(r"`([a-z-]+)`", sentence.split(";")[0]) if name in parsers}
    assert documented == {name for name, parser in parsers.items() if "--no-progress" in options(parser)}
    # Every flag that a subcommand's section names exists in its --help, and every command shown there parses.
    sections = {name: part for part in text.split("\n## `")[1:] for name in [part.split("`", 1)[0]]}
    assert set(sections) == set(parsers)
    for name, section in sections.items():
        section = section.split("\n## ", 1)[0]
        for flag in set(re.findall(r"(?<![\w-])--[a-z][a-z-]*", section)):
            assert flag in options(parsers[name]) | {"--help", "--debug"}, f"docs/cli.md's {name} section names {flag}"
        for block in re.findall(r"```bash\n(.*?)```", section, re.S):
            for line in block.replace("\\\n", " ").splitlines():
                if line.startswith("sb3-pixgoal ") and "..." not in line:  # "..." stands for any flags
                    build_parser().parse_args(shlex.split(line.split("#", 1)[0])[1:])
