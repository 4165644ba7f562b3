"""``sb3-pixgoal train``: hyperparameters from the shipped zoo entry, flags on top, evaluation and TensorBoard logs."""

import csv
import json

from sb3_pixgoal import ContrastiveTD3
from sb3_pixgoal.cli import main
from sb3_pixgoal.zoo.config import load_zoo_entry

TINY = '{"net_arch": [32, 32], "features_extractor_kwargs": {"features_dim": 16, "n_filters": [8, 8], "strides": [2, 2]}}'


def test_train_reads_the_zoo_entry_and_writes_everything(tmp_path, capsys):
    out = tmp_path / "run"
    main(
        [
            "train",
            "--env",
            "PixelGoalPointMass-v0",
            "--timesteps",
            "24",
            "--output",
            str(out),
            "--image-size",
            "36",
            "--episode-length",
            "4",
            "--learning-starts",
            "8",
            "--buffer-size",
            "200",
            "--batch-size",
            "8",
            "--eval-freq",
            "12",
            "--n-eval",
            "2",
            "--eval-episodes",
            "1",
            "--policy-kwargs",
            TINY,
            "--log-formats",
            "csv,tensorboard",
        ]
    )
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["num_timesteps"] == 24 and summary["n_updates"] > 0
    assert summary["wall_clock_s"] is not None  # training time, whole seconds of progress.csv (0 for this tiny run)

    model = ContrastiveTD3.load(out / "model.zip", device="cpu")
    zoo, _ = load_zoo_entry("PixelGoalPointMass-v0")
    assert model.gamma == zoo["gamma"] and model.encoder_tau == zoo["encoder_tau"]  # from the config
    assert model.batch_size == 8 and model.learning_starts == 8  # flags win
    assert model.replay_buffer_kwargs["reward_fn"] == zoo["replay_buffer_kwargs"]["reward_fn"]
    assert model.observation_space["observation"].shape == (3, 36, 36)
    # point_mass's entry acts with the target actor; the online one's evaluation is an opt-in diagnostic
    assert zoo["policy_kwargs"]["predict_with_target_actor"] and model.policy.predict_with_target_actor

    evaluations = [json.loads(line) for line in (out / "evaluations.jsonl").read_text().splitlines()]
    # The evaluation at step 24 runs before that step's update: the final model is evaluated after it.
    assert [e["timesteps"] for e in evaluations] == [12, 24, 24] and all(e["n_episodes"] == 2 for e in evaluations)
    assert evaluations[-1]["n_updates"] == summary["n_updates"] > evaluations[-2]["n_updates"]
    assert not any("online_actor" in e or "critic_at_goal" in e for e in evaluations)
    # The summary reports the final evaluation on the development set, not the rollout episodes
    assert summary["success_rate"] == evaluations[-1]["success_rate"] and summary["eval_pairs"] == 2
    assert summary["eval_set"] == "dev" and 0.0 <= summary["success_rate_se"] <= 0.5
    assert (out / "best_model.zip").exists() and (out / "rollouts.png").stat().st_size > 0
    assert list(out.glob("events.out.tfevents.*")), "no TensorBoard event file"
    assert "eval/success_rate" in (out / "progress.csv").read_text().splitlines()[0]


def test_train_without_config_uses_algorithm_defaults(tmp_path, capsys):
    out = tmp_path / "run"
    main(
        [
            "train",
            "--env",
            "PixelGoalReacher-v0",
            "--config",
            "none",
            "--timesteps",
            "10",
            "--output",
            str(out),
            "--image-size",
            "36",
            "--episode-length",
            "4",
            "--learning-starts",
            "6",
            "--buffer-size",
            "100",
            "--batch-size",
            "4",
            "--eval-episodes",
            "1",
            "--n-eval",
            "2",
            "--policy-kwargs",
            TINY,
            "--log-formats",
            "csv",
        ]
    )
    model = ContrastiveTD3.load(out / "model.zip", device="cpu")
    assert model.replay_buffer_kwargs == {}  # the buffer's own default reward


def test_train_wraps_the_training_env_with_the_entrys_env_wrapper(tmp_path, capsys, monkeypatch):
    from gymnasium.wrappers import TimeLimit

    limits = []
    init = TimeLimit.__init__

    def recording_init(self, env, max_episode_steps):
        init(self, env, max_episode_steps)
        limits.append(max_episode_steps)

    monkeypatch.setattr(TimeLimit, "__init__", recording_init)
    config = tmp_path / "config.yml"
    config.write_text(
        "PixelGoalPointMass-v0:\n"
        "  gamma: 0.9\n"
        "  env_wrapper:\n"
        "    - gymnasium.wrappers.TimeLimit:\n"
        "        max_episode_steps: 2\n"
    )
    out = tmp_path / "run"
    main(
        ["train", "--env", "PixelGoalPointMass-v0", "--config", str(config), "--timesteps", "12", "--output", str(out),
         "--image-size", "36", "--episode-length", "4", "--learning-starts", "6", "--buffer-size", "100",
         "--batch-size", "4", "--eval-freq", "0", "--eval-episodes", "1", "--n-eval", "2", "--policy-kwargs", TINY,
         "--log-formats", "csv"]
    )  # fmt: skip
    assert ContrastiveTD3.load(out / "model.zip", device="cpu").gamma == 0.9
    # The training env alone is wrapped, with the entry's kwargs: its 4-step episodes end after 2 steps.
    assert limits == [2]
    with open(out / "progress.csv") as file:
        lengths = {float(row["rollout/ep_len_mean"]) for row in csv.DictReader(file) if row["rollout/ep_len_mean"]}
    assert lengths == {2.0}


def test_train_takes_its_length_from_the_zoo_entry(tmp_path, capsys):
    config = tmp_path / "config.yml"
    config.write_text("PixelGoalPointMass-v0:\n  n_timesteps: 1.2e1\n  learning_starts: 6\n  batch_size: 4\n")
    out = tmp_path / "run"
    main(
        ["train", "--env", "PixelGoalPointMass-v0", "--config", str(config), "--output", str(out), "--image-size", "36",
         "--episode-length", "4", "--buffer-size", "100", "--eval-episodes", "0", "--n-eval", "2", "--policy-kwargs", TINY,
         "--log-formats", "csv", "--no-progress"]
    )  # fmt: skip
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    # An entry without train_freq trains at ContrastiveTD3's default, one update per 2 agent steps: at steps 8, 10 and 12.
    assert summary["timesteps"] == summary["num_timesteps"] == 12 and summary["n_updates"] == 3
