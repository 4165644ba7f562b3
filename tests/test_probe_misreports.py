"""Misreports and tracebacks found by probing: each test reproduces one defect, then checks its fix.

A model that takes another env's id, a ``predict`` that mixes batch sizes, ``summary`` / ``plot`` pooling runs of other
envs or other pairs or hiding a NaN, and inputs that gave a traceback instead of one line.
"""

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import sb3_pixgoal  # noqa: F401  (registers the envs)
from sb3_pixgoal import ContrastiveTD3
from sb3_pixgoal.cli import main

ENV_KWARGS = dict(image_size=36, episode_length=5)
TINY_POLICY = dict(net_arch=[32, 32], features_extractor_kwargs=dict(features_dim=16, n_filters=(8, 8), strides=(2, 2)))


def make_env(env_id: str) -> gym.Env:
    return gym.make(env_id, **ENV_KWARGS)


@pytest.fixture(scope="module")
def point_mass_zip(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A point_mass model at 36 px, trained 20 steps."""
    model = ContrastiveTD3(
        "MultiInputPolicy",
        make_env("PixelGoalPointMass-v0"),
        buffer_size=100,
        learning_starts=10,
        batch_size=8,
        policy_kwargs=TINY_POLICY,
        seed=0,
        device="cpu",
    )
    model.learn(20)
    path = tmp_path_factory.mktemp("models") / "pm.zip"
    model.save(path)
    return path


def test_predict_refuses_keys_of_different_batch_sizes(point_mass_zip: Path) -> None:
    model = ContrastiveTD3.load(point_mass_zip, device="cpu")
    obs, _ = make_env("PixelGoalPointMass-v0").reset(seed=0)
    mixed = {key: np.stack([value] * 3) for key, value in obs.items()}
    mixed["desired_goal"] = obs["desired_goal"]  # one goal, unbatched, beside three frames
    with pytest.raises(ValueError, match=r"observation \(3, 3, 36, 36\).*desired_goal \(3, 36, 36\)"):
        model.predict(mixed)
    mixed["desired_goal"] = np.stack([obs["desired_goal"]] * 2)  # batched, but 2 against 3
    with pytest.raises(ValueError, match="desired_goal"):
        model.predict(mixed)
    # Batched alike, or unbatched alike, predicts as before.
    assert model.predict({key: np.stack([value] * 3) for key, value in obs.items()})[0].shape == (3, 2)
    assert model.predict(obs)[0].shape == (2,)


def test_load_refuses_an_env_of_another_id_unless_adopted(point_mass_zip: Path, tmp_path: Path) -> None:
    reacher = make_env("PixelGoalReacher-v0")
    with pytest.raises(ValueError, match=r"trained on PixelGoalPointMass-v0.*PixelGoalReacher-v0.*adopt_env=True"):
        ContrastiveTD3.load(point_mass_zip, env=reacher, device="cpu")
    model = ContrastiveTD3.load(point_mass_zip, env=reacher, device="cpu", adopt_env=True)
    assert model.env_id == model.policy.env_id == "PixelGoalReacher-v0"
    model.learn(20)
    model.save(tmp_path / "reacher.zip")
    assert ContrastiveTD3.load(tmp_path / "reacher.zip", device="cpu").env_id == "PixelGoalReacher-v0"
    # The env it was trained on loads as before.
    assert ContrastiveTD3.load(point_mass_zip, env=make_env("PixelGoalPointMass-v0"), device="cpu").env_id == (
        "PixelGoalPointMass-v0"
    )


def test_set_env_checks_the_env_id_and_the_spaces(point_mass_zip: Path) -> None:
    model = ContrastiveTD3.load(point_mass_zip, env=make_env("PixelGoalPointMass-v0"), device="cpu")
    model.learn(20)  # a replay buffer of point_mass states
    with pytest.raises(ValueError, match=r"trained on PixelGoalPointMass-v0.*PixelGoalReacher-v0.*adopt_env=True"):
        model.set_env(make_env("PixelGoalReacher-v0"))
    # Adopting an env whose transitions the buffer cannot hold is refused too, before learn() would fail.
    with pytest.raises(ValueError, match=r"replay buffer holds .* of PixelGoalPointMass-v0"):
        model.set_env(make_env("PixelGoalReacher-v0"), adopt_env=True)
    with pytest.raises(ValueError, match=r"gives observations .*48, 48.*36, 36.*trained on PixelGoalPointMass-v0"):
        model.set_env(gym.make("PixelGoalPointMass-v0", image_size=48, episode_length=5))
    assert model.env_id == "PixelGoalPointMass-v0"
    fresh = ContrastiveTD3.load(point_mass_zip, device="cpu")  # no env, an empty buffer
    fresh.set_env(make_env("PixelGoalReacher-v0"), adopt_env=True)
    assert fresh.env_id == fresh.policy.env_id == "PixelGoalReacher-v0"
    fresh.learn(20)


def write_run(folder: Path, success: list[float], env: str | None = None, pairs: str | None = None) -> Path:
    """A run folder: its ``evaluations.jsonl`` (scored on ``pairs``), and an ``args.json`` naming ``env`` if given."""
    folder.mkdir(parents=True)
    lines = [dict(success_rate=s, success_any=s, final_distance=1.0, timesteps=200 * (i + 1), n_updates=100 * (i + 1))
             for i, s in enumerate(success)]  # fmt: skip
    for line in lines:
        if pairs is not None:
            line.update(eval_set="dev", protocol="pairs", eval_pairs=pairs)
    (folder / "evaluations.jsonl").write_text("".join(json.dumps(line) + "\n" for line in lines))
    if env is not None:
        (folder / "args.json").write_text(json.dumps(dict(env=env, run_id="x")))
    return folder


def one_line_error(capsys: pytest.CaptureFixture, *argv: str) -> str:
    """Run ``sb3-pixgoal ARGV``, check that it exits 2 with one line on stderr, and return that line."""
    with pytest.raises(SystemExit) as exit_info:
        main(list(argv))
    err = capsys.readouterr().err
    assert exit_info.value.code == 2, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    return err.strip()


@pytest.mark.parametrize("command", ["summary", "plot"])
def test_runs_of_different_envs_are_not_pooled(tmp_path: Path, capsys: pytest.CaptureFixture, command: str) -> None:
    point_mass = write_run(tmp_path / "mixed" / "pm", [0.9, 0.9, 0.9], env="PixelGoalPointMass-v0", pairs="aaaa")
    reacher = write_run(tmp_path / "mixed" / "re", [0.1, 0.1, 0.1], env="PixelGoalReacher-v0", pairs="bbbb")
    extra = ["--output", str(tmp_path / "c.png")] if command == "plot" else ["--reps", "50"]
    line = one_line_error(capsys, command, str(tmp_path / "mixed"), *extra)
    assert line.startswith(f"sb3-pixgoal {command}: error: Group 'mixed' pools runs of different envs: "), line
    assert f"{point_mass} (PixelGoalPointMass-v0)" in line and f"{reacher} (PixelGoalReacher-v0)" in line, line
    assert "--labels" in line
    # Given one label each, they are two groups.
    main([command, str(point_mass), str(reacher), "--labels", "pm", "re", *extra])
    assert set(json.loads(capsys.readouterr().out.strip().splitlines()[-1])["groups"]) == {"pm", "re"}


@pytest.mark.parametrize("command", ["summary", "plot"])
def test_runs_scored_on_different_pairs_are_not_pooled(tmp_path: Path, capsys: pytest.CaptureFixture, command: str) -> None:
    first = write_run(tmp_path / "g" / "seed0", [0.5, 0.5, 0.5], env="PixelGoalPointMass-v0", pairs="aaaa")
    second = write_run(tmp_path / "g" / "seed1", [0.7, 0.7, 0.7], env="PixelGoalPointMass-v0", pairs="bbbb")
    extra = ["--output", str(tmp_path / "c.png")] if command == "plot" else ["--reps", "50"]
    line = one_line_error(capsys, command, str(tmp_path / "g"), *extra)
    assert line.startswith(f"sb3-pixgoal {command}: error: Group 'g' pools runs scored on different evaluation sets"), line
    assert f"{first} (eval_pairs aaaa)" in line and f"{second} (eval_pairs bbbb)" in line, line


def test_eval_files_of_different_pairs_are_not_pooled(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    for seed, (pairs, env) in enumerate([("aaaa", "PixelGoalPointMass-v0"), ("bbbb", "PixelGoalPointMass-v0")]):
        run = write_run(tmp_path / "g" / f"seed{seed}", [0.5, 0.5, 0.5])
        (run / "test.json").write_text(json.dumps(dict(success_rate=0.5 + seed / 10, env=env, eval_pairs=pairs)))
    line = one_line_error(capsys, "summary", str(tmp_path / "g"), "--eval-file", "test.json", "--reps", "50")
    assert "pools runs scored on different evaluation sets" in line
    assert f"{tmp_path / 'g' / 'seed0' / 'test.json'} (eval_pairs aaaa)" in line, line
    (tmp_path / "g" / "seed1" / "test.json").write_text(json.dumps(dict(success_rate=0.6, env="PixelGoalReacher-v0")))
    line = one_line_error(capsys, "summary", str(tmp_path / "g"), "--eval-file", "test.json", "--reps", "50")
    assert "pools runs of different envs" in line and "(PixelGoalReacher-v0)" in line, line


@pytest.mark.parametrize("command", ["summary", "plot"])
def test_a_nan_success_rate_is_an_error_naming_the_run_and_the_evaluation(
    tmp_path: Path, capsys: pytest.CaptureFixture, command: str
) -> None:
    write_run(tmp_path / "g" / "seed0", [0.5, 0.5, 0.5])
    run = write_run(tmp_path / "g" / "seed1", [0.5, float("nan"), 0.5])
    extra = ["--output", str(tmp_path / "c.png")] if command == "plot" else ["--reps", "50"]
    line = one_line_error(capsys, command, str(tmp_path / "g"), *extra)
    expected = f"sb3-pixgoal {command}: error: {run / 'evaluations.jsonl'}: the evaluation at 200 updates (400 steps) "
    assert line.startswith(expected + "has success_rate NaN"), line
    # The same in an --eval-file.
    (run / "test.json").write_text(json.dumps(dict(success_rate=float("nan"))))
    (tmp_path / "g" / "seed0" / "test.json").write_text(json.dumps(dict(success_rate=0.5)))
    if command == "summary":
        line = one_line_error(capsys, command, str(tmp_path / "g"), "--eval-file", "test.json", "--reps", "50")
        assert line.startswith(f"sb3-pixgoal summary: error: {run / 'test.json'}: the evaluation has success_rate NaN")


def test_summary_reps_below_one_and_a_line_without_n_updates(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    run = write_run(tmp_path / "g" / "seed0", [0.5, 0.5, 0.5])
    line = one_line_error(capsys, "summary", str(run), "--reps", "0")
    assert line == "sb3-pixgoal summary: error: --reps must be >= 1, got 0.", line
    path = run / "evaluations.jsonl"
    path.write_text(path.read_text() + json.dumps(dict(success_rate=0.5, timesteps=800)) + "\n")
    for command in (["summary", str(run), "--reps", "50"], ["plot", str(run), "--output", str(tmp_path / "c.png")]):
        line = one_line_error(capsys, *command)
        assert line.startswith(f"sb3-pixgoal {command[0]}: error: {path}, line 4, has no n_updates"), line


def test_pretrain_encoder_on_a_truncated_dataset_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from sb3_pixgoal.data.datasets import collect_dataset, save_dataset

    save_dataset(str(tmp_path / "data.npz"), **collect_dataset(make_env("PixelGoalPointMass-v0"), 2, progress_bar=False))
    whole = (tmp_path / "data.npz").read_bytes()
    (tmp_path / "cut.npz").write_bytes(whole[: len(whole) // 2])  # a kill or a full disk mid-write
    line = one_line_error(capsys, "pretrain-encoder", str(tmp_path / "cut.npz"), "--output", str(tmp_path / "enc.pt"))
    assert line.startswith(f"sb3-pixgoal pretrain-encoder: error: {tmp_path / 'cut.npz'} is not a whole dataset .npz"), line
    assert line.endswith("collect it again with `sb3-pixgoal collect`.")


@pytest.fixture(scope="module")
def stock_td3_zip(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A stock SB3 TD3 trained on point_mass at 36 px: its zip records no env id."""
    from stable_baselines3 import TD3

    model = TD3("MultiInputPolicy", make_env("PixelGoalPointMass-v0"), buffer_size=100, learning_starts=10, batch_size=8,
                policy_kwargs=dict(net_arch=[16]), seed=0, device="cpu")  # fmt: skip
    model.learn(12)
    path = tmp_path_factory.mktemp("stock") / "td3.zip"
    model.save(path)
    return path


def test_eval_of_a_zip_that_names_no_env(stock_td3_zip: Path, point_mass_zip: Path, capsys: pytest.CaptureFixture) -> None:
    flags = ["--algo", "td3", "--n-pairs", "2", "--episode-length", "5", "--output", "", "--no-progress"]
    # Without --env it was scored on the default env (reacher) without a word: now it needs --env.
    line = one_line_error(capsys, "eval", str(stock_td3_zip), *flags)
    assert line == (
        f"sb3-pixgoal eval: error: The model records no env id ({stock_td3_zip}: a stock SB3 zip, or one saved before "
        "sb3-pixgoal recorded it): pass --env, the env it was trained on."
    )
    # With --env, it is scored there, and a one-line warning names the zip and the env.
    main(["eval", str(stock_td3_zip), "--env", "PixelGoalPointMass-v0", *flags])
    captured = capsys.readouterr()
    assert captured.err.strip().splitlines() == [
        f"sb3-pixgoal eval: warning: The model records no env id ({stock_td3_zip}: a stock SB3 zip, or one saved before "
        "sb3-pixgoal recorded it): it acts in --env PixelGoalPointMass-v0 as given, and only the observation and action "
        "spaces are checked."
    ]
    assert json.loads(captured.out.strip().splitlines()[-1])["env"] == "PixelGoalPointMass-v0"
    # A model that records its env is scored there without --env.
    main(["eval", str(point_mass_zip), *flags[2:]])
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["env"] == "PixelGoalPointMass-v0"
