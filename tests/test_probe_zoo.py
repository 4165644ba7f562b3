"""Every mistake in what ``python -m sb3_pixgoal.zoo train`` and ``sb3-pixgoal train --config`` read is one line.

Each case gave a traceback from rl-zoo3 (or a TypeError that named neither file nor key) before these checks.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

import sb3_pixgoal
from sb3_pixgoal.cli import main as cli_main
from sb3_pixgoal.zoo.config import find_zoo_config, parse_zoo_entry, read_zoo_entry
from sb3_pixgoal.zoo.launcher import main as zoo_main

REPO_ROOT = Path(sb3_pixgoal.__file__).resolve().parent.parent
SHIPPED = Path(find_zoo_config()).read_text()


def edited(tmp_path: Path, old: str, new: str) -> str:
    """:return: The path of a copy of the shipped config with ``old`` (once, in reacher's entry) replaced by ``new``."""
    assert old in SHIPPED
    path = tmp_path / "conf.yml"
    path.write_text(SHIPPED.replace(old, new, 1))
    return str(path)


def written(tmp_path: Path, text: str) -> str:
    path = tmp_path / "conf.yml"
    path.write_text(text)
    return str(path)


#: (case, a function of tmp_path giving the launcher's arguments after ``train``, the start of the message after
#: ``error: `` (``{conf}`` for the config's path)).
CASES = [
    ("missing config", lambda t: ["-conf", str(t / "missing.yml")], "No file {missing}: give -conf a zoo YAML"),
    ("malformed YAML", lambda t: ["-conf", written(t, "PixelGoalReacher-v0:\n  batch_size: [1,\n")],
     "{conf} is not valid YAML (line 3, column 1: expected the node content"),
    ("YAML not a mapping", lambda t: ["-conf", written(t, "- a\n- b\n")], "{conf} is not a zoo config"),
    ("env missing from the YAML", lambda t: ["--env", "PixelGoalDMC-v0"],
     f"{find_zoo_config()} has no entry for 'PixelGoalDMC-v0'; it has ["),
    ("unknown env id", lambda t: ["--env", "Nope-v0"], "Unknown --env 'Nope-v0': give a registered env id"),
    ("misspelled key", lambda t: ["-conf", edited(t, "  batch_size: 128\n", "  batch_sise: 128\n")],
     "{conf}: PixelGoalReacher-v0 sets batch_sise, which is neither a ContrastiveTD3 argument nor an rl-zoo3 key: "
     "did you mean batch_size?"),
    ("wrong type", lambda t: ["-conf", edited(t, "  batch_size: 128\n", "  batch_size: eight\n")],
     "{conf}: PixelGoalReacher-v0 sets batch_size: 'eight', which is not a whole number"),
    ("top-level policy option",
     lambda t: ["-conf", edited(t, "  tau: 0.01\n", "  tau: 0.01\n  predict_with_target_actor: true\n")],
     "{conf}: PixelGoalReacher-v0 sets predict_with_target_actor, a policy option: write policy_kwargs: "),
    ("unknown policy", lambda t: ["-conf", edited(t, "'MultiInputPolicy'", "'MultiInputPolicyy'")],
     "{conf}: PixelGoalReacher-v0 sets policy: 'MultiInputPolicyy', not a policy"),
    ("bad n_timesteps", lambda t: ["-conf", edited(t, "  n_timesteps: 31000\n", "  n_timesteps: lots\n")],
     "{conf}: PixelGoalReacher-v0 sets n_timesteps: 'lots', which is not a whole number >= 1"),
    ("-params key typo", lambda t: ["-params", "batch_sise:8"], "-params sets batch_sise, which is neither"),
    ("-params syntax", lambda t: ["-params", "batch_size:(8"], "-params 'batch_size:(8': '(8' is not a Python expression"),
    ("-params without a colon", lambda t: ["-params", "batch_size"], "-params 'batch_size' is not KEY:VALUE"),
    ("-params wrong type", lambda t: ["-params", "batch_size:'eight'"],
     "-params sets batch_size: 'eight', which is not a whole number"),
]  # fmt: skip


@pytest.mark.parametrize(("case", "arguments", "expected"), CASES, ids=[case for case, _, _ in CASES])
def test_zoo_train_mistakes_are_one_line(
    case: str, arguments, expected: str, tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", list(sys.argv))  # the launcher hands rl-zoo3 its arguments in sys.argv
    argv = ["train", *(["--env", "PixelGoalReacher-v0"] if "--env" not in arguments(tmp_path) else [])]
    argv += [*arguments(tmp_path), "-n", "20", "-f", str(tmp_path / "logs")]
    with pytest.raises(SystemExit) as exit_info:
        zoo_main(argv)
    err = capsys.readouterr().err
    assert exit_info.value.code == 2, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    message = expected.format(conf=tmp_path / "conf.yml", missing=tmp_path / "missing.yml")
    assert err.startswith(f"python -m sb3_pixgoal.zoo train: error: {message}"), err
    assert not (tmp_path / "logs").exists()  # refused before rl-zoo3 made its folders


def test_the_console_form_is_one_line(tmp_path: Path) -> None:
    env = dict(os.environ, MUJOCO_GL="egl", OMP_NUM_THREADS="1", PYTHONPATH=str(REPO_ROOT))
    command = [sys.executable, "-m", "sb3_pixgoal.zoo", "train", "--env", "PixelGoalReacher-v0", "-params", "batch_sise:8"]
    result = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert "-params sets batch_sise" in result.stderr


def test_train_config_reads_a_number_yaml_left_as_a_string(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    # YAML 1.1 reads 2e2 and 1e-2 (no dot) as strings; docs/zoo.md promises numbers.
    path = edited(tmp_path, "  buffer_size: 100000\n", "  buffer_size: 2e2\n")
    Path(path).write_text(Path(path).read_text().replace("  tau: 0.01\n", "  tau: 1e-2\n", 1))
    hyperparams, _ = parse_zoo_entry(read_zoo_entry("PixelGoalReacher-v0", path))
    assert hyperparams["buffer_size"] == 200 and isinstance(hyperparams["buffer_size"], int)
    assert hyperparams["tau"] == 0.01
    # A word is no number: one line naming the file, the entry and the key, before anything is written.
    path = edited(tmp_path, "  batch_size: 128\n", "  batch_size: eight\n")
    with pytest.raises(SystemExit) as exit_info:
        cli_main(["train", "--env", "PixelGoalReacher-v0", "--config", path, "--output", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and len(err.strip().splitlines()) == 1, err
    assert err.startswith(f"sb3-pixgoal train: error: {path}: PixelGoalReacher-v0 sets batch_size: 'eight', which is not")
    assert not (tmp_path / "run").exists()
    path = edited(tmp_path, "  buffer_size: 100000\n", "  buffer_size: 250.5\n")
    with pytest.raises(ValueError, match=r"sets buffer_size: 250.5, which is not a whole number"):
        read_zoo_entry("PixelGoalReacher-v0", path)
