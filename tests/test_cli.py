"""End-to-end runs of the ``sb3-pixgoal`` subcommands on tiny configs (36x36 frames, episodes of 5 steps)."""

import contextlib
import io
import json
import subprocess
import sys
from pathlib import Path

import cv2
import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import TD3

from sb3_pixgoal import ContrastiveTD3, PixelEncoder, load_pixel_encoder, save_pixel_encoder
from sb3_pixgoal.cli import build_parser, main
from sb3_pixgoal.cli.common import load_model
from sb3_pixgoal.cli.plot import aggregate
from sb3_pixgoal.data.datasets import load_dataset, save_dataset
from sb3_pixgoal.training.eval_sets import make_eval_pairs, pairs_digest

ENV_ID = "PixelGoalPointMass-v0"
TINY = ["--image-size", "36", "--episode-length", "5"]
QUIET = ["--no-progress"]
COMMANDS = ("train", "eval", "collect", "pretrain-encoder", "heatmap", "plot", "select-goals")


def cli(*argv: str) -> dict:
    """Run ``sb3-pixgoal`` in-process and return the JSON summary it prints (with ``--debug``: errors raise)."""
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        main(["--debug", *argv])
    return json.loads(stdout.getvalue().strip().splitlines()[-1])


def read_png(path: str | Path, min_size: int = 50) -> np.ndarray:
    image = cv2.imread(str(path))
    assert image is not None, f"{path} is not a readable image"
    assert min(image.shape[:2]) >= min_size and image.std() > 5, "image is blank or tiny"
    return image


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("cli")


@pytest.fixture(scope="module")
def dataset(workdir: Path) -> str:
    path = str(workdir / "data" / "point_mass.npz")
    summary = cli("collect", "--env", ENV_ID, "--episodes", "5", *TINY, "--seed", "3", "--output", path, *QUIET)
    assert summary["frames"] == [5, 6, 3, 36, 36]
    return path


@pytest.fixture(scope="module")
def tiny_model(workdir: Path) -> tuple[str, str]:
    env = gym.make(ENV_ID, image_size=36, episode_length=5)
    policy_kwargs = dict(net_arch=[32, 32], features_extractor_kwargs=dict(features_dim=16, n_filters=(8, 8), strides=(2, 2)))
    model = ContrastiveTD3(
        "MultiInputPolicy", env, buffer_size=200, learning_starts=10, batch_size=8, policy_kwargs=policy_kwargs, device="cpu"
    )
    model.learn(20)
    model.save(workdir / "model.zip")
    model.save_replay_buffer(workdir / "buffer.pkl")
    return str(workdir / "model.zip"), str(workdir / "buffer.pkl")


@pytest.fixture(scope="module")
def tiny_encoder(workdir: Path) -> str:
    th.manual_seed(0)
    path = str(workdir / "random_encoder.pt")
    save_pixel_encoder(PixelEncoder((3, 36, 36), features_dim=16, n_filters=(8, 8), strides=(2, 2)), path)
    return path


def test_help() -> None:
    # The installed console script (a real subprocess), then every subcommand's --help in-process.
    script = Path(sys.executable).parent / "sb3-pixgoal"
    result = subprocess.run([str(script), "--help"], capture_output=True, text=True, timeout=600, check=True)
    for command in COMMANDS:
        assert command in result.stdout
    for command in COMMANDS:
        with pytest.raises(SystemExit) as exit_info, contextlib.redirect_stdout(io.StringIO()) as out:
            build_parser().parse_args([command, "--help"])
        assert exit_info.value.code == 0 and "--output" in out.getvalue()


def test_collect_format_and_states_match_frames(dataset: str) -> None:
    data = load_dataset(dataset)
    assert data["frames"].dtype == np.uint8 and data["frames"].shape == (5, 6, 3, 36, 36)
    assert data["actions"].dtype == np.float32 and data["actions"].shape == (5, 5, 2)
    assert data["states"].dtype == np.float32 and data["states"].shape == (5, 6, 2)
    assert data["goal_frames"].dtype == np.uint8 and data["goal_frames"].shape == (5, 3, 36, 36)
    assert data["goal_states"].dtype == np.float32 and data["goal_states"].shape == (5, 2)
    assert (data["env_id"], data["image_size"], data["action_repeat"]) == (ENV_ID, 36, 10)
    assert np.abs(data["actions"]).max() <= 1.0 and data["actions"].std() > 0.1
    with np.load(dataset) as raw:  # the on-disk form, for readers that skip load_dataset
        assert raw["env_id"].shape == () and raw["env_id"].dtype.kind == "U" and raw["image_size"].dtype.kind == "i"
    assert not np.array_equal(data["frames"][:, 0], data["frames"][:, -1]), "the mass never moved"
    # Re-render recorded states: the image must be the recorded frame (and the goal image the goal frame).
    env = gym.make(ENV_ID, image_size=36, episode_length=5)
    for episode, step in [(0, 0), (1, 3), (4, 5)]:
        options = dict(start_state=data["states"][episode, step], goal_state=data["goal_states"][episode])
        obs, _ = env.reset(options=options)
        np.testing.assert_array_equal(obs["observation"], data["frames"][episode, step])
        np.testing.assert_array_equal(obs["desired_goal"], data["goal_frames"][episode])


def test_dataset_validation(dataset: str, workdir: Path) -> None:
    data = load_dataset(dataset)
    path = str(workdir / "copy.npz")
    save_dataset(path, **data)
    np.testing.assert_array_equal(load_dataset(path)["states"], data["states"])
    with pytest.raises(ValueError, match="'frames' must be a uint8"):
        save_dataset(path, **dict(data, frames=data["frames"].astype(np.float32)))
    with pytest.raises(ValueError, match="missing keys"):
        save_dataset(path, **{key: value for key, value in data.items() if key != "goal_states"})
    with pytest.raises(ValueError, match="'actions' has shape"):
        save_dataset(path, **dict(data, actions=data["actions"][:, :3]))
    with pytest.raises(ValueError, match="image_size"):
        save_dataset(path, **dict(data, image_size=64))


def test_collect_with_model(tiny_model: tuple[str, str], workdir: Path) -> None:
    path = workdir / "model_data.npz"
    summary = cli("collect", "--model", tiny_model[0], "--episodes", "2", *TINY, "--output", str(path), *QUIET)
    assert summary["policy"] == tiny_model[0]
    assert load_dataset(str(path))["actions"].shape == (2, 5, 2)


def test_eval_fixed_set(tiny_model: tuple[str, str], workdir: Path) -> None:
    args = ["eval", tiny_model[0], "--env", ENV_ID, "--protocol", "paper", "--n-starts", "2", "--n-goals", "3"]
    args += ["--episode-length", "5", *QUIET]
    first = cli(*args, "--n-parallel", "4", "--output", str(workdir / "eval1.json"))
    second = cli(*args, "--output", str(workdir / "eval2.json"))
    assert first["n_episodes"] == 6 and first["image_size"] == 36  # read from the model
    assert 0.0 <= first["success_rate"] <= first["success_any"] <= 1.0 and first["final_distance"] > 0
    # Same pairs whatever the batching, and the same as the training callback's evaluation set.
    env = gym.make(ENV_ID, image_size=36, episode_length=5)
    digest = pairs_digest(make_eval_pairs(env, "dev", "paper", n_starts=2, n_goals=3))
    assert first["eval_pairs"] == second["eval_pairs"] == digest and first["eval_set"] == "dev"
    for key in ("success_rate", "success_any", "final_distance"):
        assert first[key] == pytest.approx(second[key])
    # One success rate per goal, whose mean over the equal-sized goal groups is the success rate.
    assert len(first["success_by_goal"]) == 3 and first["success_by_goal"] == second["success_by_goal"]
    assert np.mean(first["success_by_goal"]) == pytest.approx(first["success_rate"])
    written = json.loads((workdir / "eval1.json").read_text())
    assert written["eval_pairs"] == first["eval_pairs"] and written["success_rate"] == first["success_rate"]
    other_set = cli(*args, "--eval-set", "test", "--output", "")
    assert other_set["eval_pairs"] != first["eval_pairs"] and "output" not in other_set
    # The default: the development pairs, each with its own goal, with the standard error of the rate.
    pairs = cli("eval", tiny_model[0], "--env", ENV_ID, "--n-pairs", "4", "--episode-length", "5", "--output", "", *QUIET)
    assert pairs["protocol"] == "pairs" and pairs["n_episodes"] == len(pairs["success_by_goal"]) == 4
    rate = pairs["success_rate"]
    assert pairs["success_rate_se"] == pytest.approx(np.sqrt(rate * (1 - rate) / 4))


def test_eval_a_policy_saved_alone(workdir: Path) -> None:
    env = gym.make(ENV_ID, image_size=36, episode_length=5)
    policy_kwargs = dict(net_arch=[32, 32], features_extractor_kwargs=dict(features_dim=16, n_filters=(8, 8), strides=(2, 2)))
    model = ContrastiveTD3(
        "MultiInputPolicy", env, buffer_size=100, learning_starts=5, batch_size=8, seed=0,
        policy_kwargs=dict(policy_kwargs, freeze_reward_encoder_at=3, predict_with_target_actor=True),
    )  # fmt: skip
    model.learn(12)
    model.save(workdir / "full.zip")
    model.policy.save(workdir / "policy.zip")
    assert (workdir / "policy.zip").stat().st_size < 0.7 * (workdir / "full.zip").stat().st_size  # no optimizer states
    policy = load_model(str(workdir / "policy.zip"))
    assert policy.predict_with_target_actor
    args = ["--env", ENV_ID, "--n-pairs", "3", "--episode-length", "5", "--output", "", *QUIET]
    full, alone = cli("eval", str(workdir / "full.zip"), *args), cli("eval", str(workdir / "policy.zip"), *args)
    for key in ("success_rate", "final_distance", "eval_pairs"):
        assert full[key] == alone[key]


def test_a_policy_saved_alone_names_its_env(tiny_model: tuple[str, str], workdir: Path, capsys: pytest.CaptureFixture) -> None:
    ContrastiveTD3.load(tiny_model[0], device="cpu").policy.save(workdir / "pm_policy.zip")
    args = ["--n-pairs", "2", "--episode-length", "5", "--output", "", *QUIET]
    with pytest.raises(SystemExit):  # reacher's spaces are point_mass's: only the env id tells them apart
        main(["eval", str(workdir / "pm_policy.zip"), "--env", "PixelGoalReacher-v0", *args])
    assert capsys.readouterr().err.strip().splitlines() == [
        f"sb3-pixgoal eval: error: The model was trained on {ENV_ID}, not PixelGoalReacher-v0: pass --env {ENV_ID}."
    ]
    # A file saved before policies carried their env id: evaluated on the env given, and said so.
    saved = th.load(workdir / "pm_policy.zip", weights_only=False)
    del saved["data"]["env_id"]
    th.save(saved, workdir / "old_policy.zip")
    main(["eval", str(workdir / "old_policy.zip"), "--env", ENV_ID, *args])
    assert "sb3-pixgoal eval: warning: The model records no env id" in capsys.readouterr().err


def test_eval_online_or_target_actor(tiny_model: tuple[str, str]) -> None:
    args = ["eval", tiny_model[0], "--env", ENV_ID, "--n-pairs", "4", "--episode-length", "5"]
    saved, online, target = (cli(*args, "--actor", actor, "--output", "", *QUIET) for actor in ("saved", "online", "target"))
    assert saved["final_distance"] == online["final_distance"]  # the model was saved acting with its online actor
    assert target["final_distance"] != online["final_distance"] and target["actor"] == "target"


def test_eval_other_algo(workdir: Path) -> None:
    model = TD3("MultiInputPolicy", gym.make(ENV_ID, image_size=36, episode_length=5), buffer_size=10, device="cpu")
    model.save(workdir / "td3.zip")
    summary = cli(
        "eval",
        str(workdir / "td3.zip"),
        "--algo",
        "td3",
        "--env",
        ENV_ID,
        "--n-pairs",
        "2",
        "--episode-length",
        "3",
        "--output",
        "",
        *QUIET,
    )
    assert summary["n_episodes"] == 2 and summary["algo"] == "td3"
    with pytest.raises(ValueError, match="--actor target needs a ContrastiveTD3 model"):
        cli("eval", str(workdir / "td3.zip"), "--algo", "td3", "--env", ENV_ID, "--actor", "target", *QUIET)
    with pytest.raises(ValueError, match="Unknown --algo"):
        load_model(str(workdir / "td3.zip"), "ppo2")


def test_pretrain_encoder(dataset: str, workdir: Path) -> None:
    path = workdir / "encoders" / "pretrained.pt"
    # Nearly identical point_mass frames can collapse the encoder at CURL's 1e-3 (loss stuck at ln B); these rates
    # learnt on every seed tried.
    summary = cli(
        "pretrain-encoder",
        dataset,
        "--updates",
        "100",
        "--batch-size",
        "16",
        "--features-dim",
        "16",
        "--n-filters",
        "8",
        "8",
        "--strides",
        "2",
        "2",
        "--learning-rate",
        "3e-3",
        "--contrastive-learning-rate",
        "1e-2",
        "--output",
        str(path),
        *QUIET,
    )
    assert summary["n_frames"] == 30
    assert summary["loss_last"] < summary["loss_first"] - 0.3, summary
    assert len(json.loads(path.with_suffix(".json").read_text())["losses"]) == 100
    encoder = load_pixel_encoder(str(path))
    assert encoder.features_dim == 16
    frames = th.as_tensor(load_dataset(dataset)["frames"][0])
    env = gym.make(ENV_ID, image_size=36, episode_length=5)
    model = ContrastiveTD3("MultiInputPolicy", env, buffer_size=50, policy_kwargs=dict(reward_encoder=str(path)), device="cpu")
    with th.no_grad():
        np.testing.assert_allclose(model.policy.reward_latents(frames).numpy(), encoder(frames).numpy(), atol=1e-6)


@pytest.mark.parametrize("source", ["encoder", "model"])
def test_heatmap(source: str, tiny_encoder: str, tiny_model: tuple[str, str], workdir: Path) -> None:
    path = workdir / f"heatmap_{source}.png"
    encoder_args = ["--encoder", tiny_encoder] if source == "encoder" else ["--model", tiny_model[0]]
    summary = cli("heatmap", *encoder_args, "--image-size", "36", "--n-points", "60", "--output", str(path), *QUIET)
    image = read_png(path, min_size=200)
    assert image.shape[1] > 2 * image.shape[0]  # goal image and two panels side by side
    assert summary["n_points"] == 60 and len(summary["goal_state"]) == 2
    for key in ("pearson_l2", "pearson_cosine", "spearman_l2", "spearman_cosine"):
        assert -1.0 <= summary[key] <= 1.0
    # Default goal: the seeded env's first goal; an explicit one is honoured.
    env_goal = gym.make(ENV_ID, image_size=36).reset(seed=0)[1]["goal_state"]
    np.testing.assert_allclose(summary["goal_state"], env_goal)
    given = cli(
        "heatmap",
        "--encoder",
        tiny_encoder,
        "--image-size",
        "36",
        "--n-points",
        "10",
        "--goal-x",
        "0.2",
        "--goal-y",
        "-0.1",
        "--output",
        str(path),
        *QUIET,
    )
    np.testing.assert_allclose(given["goal_state"], [0.2, -0.1], atol=1e-6)


def test_heatmap_actions(tiny_encoder: str, tiny_model: tuple[str, str], workdir: Path) -> None:
    path = workdir / "heatmap_actions.png"
    args = ["--image-size", "36", "--n-points", "40", "--goal-x", "0.1", "--goal-y", "0.1", *QUIET]
    summary = cli("heatmap", "--model", tiny_model[0], "--actions", "--output", str(path), *args)
    image = read_png(path, min_size=200)
    assert image.shape[1] > 3.8 * image.shape[0]  # goal, two distance panels and the action field (3.15 without)
    assert -1.0 <= summary["action_to_goal_cosine"] <= 1.0
    assert summary["action_norm_near_goal"] is None or 0.0 <= summary["action_norm_near_goal"] <= np.sqrt(2) + 1e-6
    with pytest.raises(ValueError, match="--actions plots a policy"):
        cli("heatmap", "--encoder", tiny_encoder, "--actions", "--output", str(path), *args)


def test_heatmap_correlation_of_a_perfect_encoder(tiny_encoder: str, workdir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # An "encoder" that reads the mass position off the image must give a strongly positive correlation.
    from sb3_pixgoal.cli import heatmap

    def centroid(frames: th.Tensor) -> th.Tensor:
        brightness = frames.float()[:, 0] * (frames.float()[:, 2] < 100)  # the yellow mass: red high, blue low
        grid = th.arange(frames.shape[-1], dtype=th.float32)
        mass = brightness.sum((1, 2)).clamp_min(1e-6)
        return th.stack([(brightness.sum(1) * grid).sum(1) / mass, (brightness.sum(2) * grid).sum(1) / mass], dim=1)

    monkeypatch.setattr(heatmap, "encoder_from_args", lambda args: centroid)
    summary = cli(
        "heatmap",
        "--encoder",
        tiny_encoder,
        "--image-size",
        "36",
        "--n-points",
        "80",
        "--output",
        str(workdir / "perfect.png"),
        *QUIET,
    )
    assert summary["spearman_l2"] > 0.9, summary


def write_run(folder: Path, success: list[float], updates_per_eval: int = 100) -> None:
    folder.mkdir(parents=True)
    lines = [
        json.dumps(
            dict(
                success_rate=s,
                success_any=s,
                final_distance=1 - s,
                n_episodes=100,
                timesteps=(i + 1) * 2 * updates_per_eval,
                n_updates=(i + 1) * updates_per_eval,
            )
        )
        for i, s in enumerate(success)
    ]
    (folder / "evaluations.jsonl").write_text("\n".join(lines) + "\n")


def test_plot(workdir: Path) -> None:
    runs = workdir / "runs"
    write_run(runs / "cosine" / "seed0", [0.0, 0.2, 0.4])
    write_run(runs / "cosine" / "seed1", [0.0, 0.4, 0.8])
    write_run(runs / "oracle" / "seed0", [0.5, 0.9])
    path = workdir / "curves.png"
    summary = cli("plot", str(runs / "cosine"), str(runs / "oracle" / "seed0"), "--output", str(path))
    read_png(path, min_size=300)
    assert set(summary["groups"]) == {"cosine", "oracle"}
    assert len(summary["groups"]["cosine"]["runs"]) == 2
    assert summary["groups"]["cosine"]["final_mean"] == pytest.approx(0.6)
    assert summary["groups"]["oracle"]["final_mean"] == pytest.approx(0.9)
    referenced = cli("plot", str(runs / "cosine"), "--reference", "LEXA=0.73", "a=b=0.5", "--output", str(path))
    assert referenced["references"] == {"LEXA": 0.73, "a=b": 0.5} and summary["references"] == {}
    labelled = cli(
        "plot",
        *(str(p) for p in sorted(runs.glob("*/seed*"))),
        "--labels",
        "a",
        "a",
        "b",
        "--band",
        "std",
        "--output",
        str(path),
    )
    assert {k: len(v["runs"]) for k, v in labelled["groups"].items()} == {"a": 2, "b": 1}
    # a peak between grid points is kept exactly, not smoothed by interpolation
    write_run(workdir / "peak" / "seed0", [0.1, 1.0, 0.3])
    assert cli("plot", str(workdir / "peak"), "--output", str(path))["groups"]["peak"]["best_mean"] == 1.0
    # seeds of different lengths: the summary stops at the shortest, the curve goes on over the longer ones
    write_run(workdir / "ragged" / "seed0", [0.0, 0.2])
    write_run(workdir / "ragged" / "seed1", [0.0, 0.4, 0.8])
    ragged = cli("plot", str(workdir / "ragged"), "--output", str(path))["groups"]["ragged"]
    assert ragged["final_mean"] == pytest.approx(0.3) and ragged["all_seeds_until_updates"] == 200
    grid, mean, _, low, high, count, _ = aggregate(
        [(np.array([1.0, 2.0]), np.array([0.0, 0.2])), (np.array([1.0, 3.0]), np.array([0.0, 0.8]))]
    )
    assert grid.tolist() == [1, 2, 3] and count.tolist() == [2, 2, 1]
    assert mean.tolist() == pytest.approx([0.0, 0.3, 0.8]) and low[-1] == high[-1] == 0.8
    write_run(workdir / "disjoint" / "seed0", [0.0, 0.2])
    write_run(workdir / "disjoint" / "seed1", [0.5, 0.5], updates_per_eval=300)  # starts after seed0 ends
    with pytest.raises(ValueError, match="share no n_updates range"):
        cli("plot", str(workdir / "disjoint"), "--output", str(path))
    with pytest.raises(ValueError, match="one label per path"):
        cli("plot", str(runs / "cosine"), "--labels", "a", "b", "--output", str(path))
    with pytest.raises(FileNotFoundError):
        cli("plot", str(workdir / "data"), "--output", str(path))
    # a run acting with its target actor: its online actor's curve from the same lines
    write_run(workdir / "target" / "seed0", [0.5, 1.0])
    lines = (workdir / "target" / "seed0" / "evaluations.jsonl").read_text().splitlines()
    online = [json.dumps(dict(json.loads(line), online_actor=dict(success_rate=0.25))) for line in lines]
    (workdir / "target" / "seed0" / "evaluations.jsonl").write_text("\n".join(online) + "\n")
    args = ("plot", str(workdir / "target"), "--output", str(path))
    assert cli(*args)["groups"]["target"]["final_mean"] == 1.0
    assert cli(*args, "--metric", "online_actor_success_rate")["groups"]["target"]["final_mean"] == 0.25
    twice = ("plot", str(workdir / "target"), str(workdir / "target"), "--output", str(path), "--metric", "success_rate")
    both = cli(*twice, "online_actor_success_rate", "--labels", "target", "online")["groups"]
    assert {label: group["final_mean"] for label, group in both.items()} == {"target": 1.0, "online": 0.25}
    with pytest.raises(ValueError, match="would mix success_rate and final_distance"):
        cli(*twice, "final_distance")
    with pytest.raises(ValueError, match="has no online_actor"):
        cli("plot", str(runs / "cosine"), "--metric", "online_actor_success_rate", "--output", str(path))


def test_select_goals_from_dataset(dataset: str, tiny_encoder: str, workdir: Path) -> None:
    output = workdir / "goals"
    summary = cli(
        "select-goals",
        "--dataset",
        dataset,
        "--encoder",
        tiny_encoder,
        "--k",
        "6",
        "--first",
        "7",
        "--output",
        str(output),
        *QUIET,
    )
    data = load_dataset(dataset)
    indices = summary["indices"]
    assert len(indices) == 6 == len(set(indices)) and indices[0] == 7 and max(indices) < 30
    states = data["states"].reshape(30, 2)
    np.testing.assert_allclose(summary["states"], states[indices], atol=1e-6)
    episode, step = summary["episode_step"][1]
    assert episode * 6 + step == indices[1]
    assert json.loads((output / "goals.json").read_text())["indices"] == indices
    with np.load(output / "goals.npz") as goals:
        np.testing.assert_array_equal(goals["frames"], data["frames"].reshape(30, 3, 36, 36)[indices])
    read_png(output / "goals.png")
    # Seeded random first goal: reproducible.
    again = [
        cli(
            "select-goals",
            "--dataset",
            dataset,
            "--encoder",
            tiny_encoder,
            "--k",
            "3",
            "--seed",
            "5",
            "--output",
            str(output),
            *QUIET,
        )["indices"]
        for _ in range(2)
    ]
    assert again[0] == again[1]
    with pytest.raises(ValueError, match="k=31"):
        cli("select-goals", "--dataset", dataset, "--encoder", tiny_encoder, "--k", "31", "--output", str(output), *QUIET)


def test_select_goals_from_buffer(tiny_model: tuple[str, str], workdir: Path) -> None:
    model_path, buffer_path = tiny_model
    summary = cli(
        "select-goals",
        "--buffer",
        buffer_path,
        "--model",
        model_path,
        "--k",
        "4",
        "--n-candidates",
        "15",
        "--output",
        str(workdir / "buffer_goals"),
        *QUIET,
    )
    assert len(set(summary["indices"])) == 4 and max(summary["indices"]) < 20  # 20 steps of one env were stored
    assert summary["n_candidates"] == 15 and "states" not in summary
    read_png(workdir / "buffer_goals" / "goals.png")
