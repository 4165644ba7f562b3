"""The actor's saturation: the statistic, its train/ logs, the dead-seed warning, and the evaluation's and summary's flags."""

import json
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.envs import BitFlippingEnv

import sb3_pixgoal  # noqa: F401
from sb3_pixgoal import ContrastiveTD3
from sb3_pixgoal.cli import main
from sb3_pixgoal.contrastive_td3.contrastive_td3 import LOGGED_STATS
from sb3_pixgoal.diagnostics.saturation import (
    ActorSaturationWarning,
    SaturationMonitor,
    action_saturation,
    action_spread,
    is_collapsed,
)
from sb3_pixgoal.training.callbacks import evaluate_goal_success
from sb3_pixgoal.training.eval_sets import make_eval_pairs


def make_model(policy_kwargs: dict, **kwargs) -> ContrastiveTD3:
    env = BitFlippingEnv(n_bits=4, continuous=True, image_obs_space=True)
    defaults = dict(buffer_size=500, learning_starts=20, batch_size=16, seed=0, device="cpu")
    return ContrastiveTD3("MultiInputPolicy", env, policy_kwargs=policy_kwargs, **{**defaults, **kwargs})


def force_to_bounds(model: ContrastiveTD3) -> None:
    """Push the actor's last layer so far that tanh sits at +-1 whatever the features (a collapsed actor)."""
    last = model.actor.mu[-2]
    with th.no_grad():
        last.weight.zero_()
        last.bias.copy_(th.tensor([100.0, -100.0, 100.0, -100.0])[: last.bias.numel()])


def test_action_saturation_counts_components_at_the_bounds() -> None:
    actions = th.tensor([[1.0, 0.0], [-0.995, 0.98], [0.5, -1.0]])
    assert action_saturation(actions).item() == pytest.approx(3 / 6)
    # Arrays and the env's own bounds: [0, 10] has its bounds at 0 and 10, within 0.05 of them.
    assert action_saturation(np.array([[0.0, 9.96], [5.0, 9.9]]), np.zeros(2), np.full(2, 10.0)) == pytest.approx(2 / 4)


def test_action_spread_is_zero_for_one_constant_action_and_scales_with_the_half_range() -> None:
    assert action_spread(th.tensor([[1.0, -1.0]] * 4)).item() == 0.0
    # std over the batch per component (0.5 and 0), over the half-range (1 and 5), averaged over components
    assert action_spread(np.array([[0.5, 5.0], [-0.5, 5.0]]), np.array([-1.0, 0.0]), np.array([1.0, 10.0])) == 0.25
    # a constant action at the bounds is a collapse; bang-bang control that follows its input, or an untrained actor's
    # near-zero constant action, is not
    assert is_collapsed(1.0, 0.0) and is_collapsed(0.5, 0.005)
    assert not is_collapsed(1.0, 0.6) and not is_collapsed(0.0, 0.0)


def test_train_logs_the_scales_and_saturation(tiny_policy_kwargs: dict) -> None:
    model = make_model(tiny_policy_kwargs)
    model.learn(60)
    values = model.logger.name_to_value
    assert all(f"train/{name}" in values for name in LOGGED_STATS)
    assert 0.0 <= values["train/actor_saturation"] <= 1.0 and values["train/latent_std"] > 0
    assert values["train/actor_pre_tanh_abs"] > 0 and "train/reward_std" in values
    force_to_bounds(model)
    model.train(gradient_steps=4, batch_size=16)
    assert model.logger.name_to_value["train/actor_saturation"] == 1.0
    assert model.logger.name_to_value["train/actor_spread"] == 0.0
    assert model.logger.name_to_value["train/actor_pre_tanh_abs"] > 50


def test_warns_once_on_an_actor_forced_to_the_bounds(tiny_policy_kwargs: dict, tmp_path: Path) -> None:
    model = make_model(tiny_policy_kwargs, policy_delay=2)
    model.learn(40)
    model.saturation_monitor = SaturationMonitor(window=5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a healthy actor does not warn
        model.train(gradient_steps=10, batch_size=16)
    force_to_bounds(model)
    first = model._n_updates
    message = r"one constant action \(spread 0.0% .*\) with 100% of its components .* last 5 actor updates"
    with pytest.warns(ActorSaturationWarning, match=message) as caught:
        model.train(gradient_steps=12, batch_size=16)  # 6 actor updates: the 5th completes the window
    fifth_actor_update = [n for n in range(first + 1, first + 13) if n % 2 == 0][4]
    assert len(caught) == 1 and model.saturation_monitor.warned_at == fifth_actor_update
    assert "docs/contrastive_td3.md#dead-seeds" in str(caught[0].message) and "\n" not in str(caught[0].message)
    # At most once per run, across a save and load too.
    model.save(tmp_path / "model")
    loaded = ContrastiveTD3.load(tmp_path / "model", env=model.env)
    assert loaded.saturation_monitor.warned_at == fifth_actor_update
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model.train(gradient_steps=12, batch_size=16)


def test_a_collapse_streak_restarts_when_the_actor_follows_its_input() -> None:
    monitor = SaturationMonitor(window=3)
    # a dead actor with one component off its bound (0.5) still counts; bang-bang control (spread 0.3) restarts it
    stats = [(1.0, 0.0), (1.0, 0.0), (1.0, 0.3), (0.5, 0.0), (1.0, 0.004)]
    assert not any(monitor.update(n, *pair) for n, pair in enumerate(stats))
    with pytest.warns(ActorSaturationWarning, match=r"spread 0.2% .* with 83% of its components .* \(update 5\)"):
        assert monitor.update(5, 1.0, 0.002)
    with pytest.raises(ValueError, match="window"):
        SaturationMonitor(window=0)


class _ConstantPolicy:
    """Not a learner: outputs one action whatever it sees, as a collapsed actor does."""

    def __init__(self, action: list[float]) -> None:
        self.action = np.asarray(action, np.float32)

    def predict(self, obs: dict, deterministic: bool = True) -> tuple[np.ndarray, None]:
        return np.tile(self.action, (len(obs["observation"]), 1)), None


def test_evaluation_reports_saturation_and_spread() -> None:
    envs = [gym.make("PixelGoalReacher-v0", image_size=36, episode_length=5) for _ in range(2)]
    pairs = make_eval_pairs(envs[0], n_pairs=3)
    collapsed = evaluate_goal_success(_ConstantPolicy([-1.0, 1.0]), envs, pairs)
    assert collapsed["action_saturation"] == 1.0 and collapsed["action_spread"] == 0.0
    rest = evaluate_goal_success(_ConstantPolicy([0.0, 0.5]), envs, pairs)
    assert rest["action_saturation"] == 0.0 and rest["action_spread"] == 0.0


def write_run(folder: Path, saturation: list[float] | None, spread: float = 0.0) -> None:
    folder.mkdir(parents=True)
    lines = [dict(success_rate=0.5, n_updates=100 * (i + 1)) for i in range(3)]
    for line, share in zip(lines, saturation or [], strict=False):
        line.update(action_saturation=share, action_spread=spread)
    (folder / "evaluations.jsonl").write_text("".join(json.dumps(line) + "\n" for line in lines))


def test_summary_flags_collapsed_runs(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    write_run(tmp_path / "main" / "seed0", [0.1, 0.05, 0.08], spread=0.5)
    write_run(tmp_path / "main" / "seed1", [0.9, 1.0, 1.0])  # one constant action at the bounds, its last three
    write_run(tmp_path / "main" / "seed2", None)  # logs from before the statistic: not flagged, not guessed
    write_run(tmp_path / "main" / "seed3", [1.0, 1.0, 1.0], spread=0.6)  # bang-bang, following its input
    main(["--debug", "summary", str(tmp_path / "main"), "--reps", "200"])
    out, err = capsys.readouterr()
    group = json.loads(out.strip().splitlines()[-1])["groups"]["main"]
    assert group["collapsed_runs"] == [str(tmp_path / "main" / "seed1")]
    assert err.count("\n") == 1
    assert "seed1: the actor gave one constant action (spread 0.0%) with 97% of its components at" in err


def test_the_pre_tanh_penalty_pulls_a_saturated_actor_back(tiny_policy_kwargs: dict) -> None:
    pre_tanh = {}
    for coef in (0.0, 1.0):
        model = make_model(tiny_policy_kwargs, policy_delay=1, pre_tanh_coef=coef, learning_rate=0.01)
        model.learn(40)
        force_to_bounds(model)
        model.train(gradient_steps=1, batch_size=16)
        first = model.logger.name_to_value["train/actor_pre_tanh_abs"]
        model.train(gradient_steps=20, batch_size=16)
        pre_tanh[coef] = (first, model.logger.name_to_value["train/actor_pre_tanh_abs"])
    # tanh's gradient has vanished at 100: without the penalty only Adam's momentum from before moves the actor (on,
    # 1.3 here); the penalty pulls it back (by 7.7)
    assert pre_tanh[0.0][1] > pre_tanh[0.0][0] - 1 and pre_tanh[1.0][1] < pre_tanh[1.0][0] - 5
    with pytest.raises(ValueError, match="pre_tanh_coef"):
        make_model(tiny_policy_kwargs, pre_tanh_coef=-0.1)
