"""
Where around one point_mass goal do a trained model's reward and critic peak? Render the mass at rest on a grid of
points around the goal (those inside the stop lines) and score each with the model's encoder reward (its reward
encoder and its buffer's ``reward_fn``, as ``reward_near_goals.py``) and with the online critic's first Q-net at the
acting actor's action and at no action. A critic that places the goal right values resting near it highest on the
goal itself; the actions show where the policy pushes from each point.

At the goal it also checks the critic against its own Bellman backup: for every action of a ``--lattice`` x
``--lattice`` grid (and no action, and the actor's), one env step from rest on the goal, then TD3's target for that
action as training computes it, the encoder reward of the next frame plus gamma times the minimum over the target
critics (two for TD3) at the target actor's next action with its smoothing noise. A frame does not show the velocity,
so Q of the resting frame also stands for the mass passing through; where Q and the backup from rest rank the actions
differently, the critic's choice at rest is not the one its own target from rest supports.

Usage: ``python experiments/value_landscape.py MODEL.zip --goal-x 0.251 --goal-y -0.277 [--half-width 0.05]
[--step 0.01] [--actor saved] [--lattice 21]``. Prints the grids (rows from high to low y); last line: one JSON object.
"""

import argparse
import json
import os
from collections.abc import Callable

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import numpy as np
import torch as th

# Scripts beside this one: TD3's smoothed target, the same model, reward and env set-up as reward_near_goals.py, and
# point_mass's stop lines.
from final_step_diagnostics import smoothed_target_q
from reward_near_goals import load_point_mass_probe
from wall_goals import stop_lines

import sb3_pixgoal  # noqa: F401
from sb3_pixgoal import ContrastiveTD3
from sb3_pixgoal.cli.evaluate import ACTORS, choose_actor
from sb3_pixgoal.data.goal_subsets import encode_frames


def grid_axis(center: float, half_width: float, step: float, low: float, high: float) -> np.ndarray:
    """
    :return: The points ``center + k * step`` with ``|k * step| <= half_width`` that lie in ``[low, high]``.
    """
    n = round(half_width / step)
    axis = center + step * np.arange(-n, n + 1)
    return axis[(axis >= low - 1e-9) & (axis <= high + 1e-9)]


def print_grid(name: str, xs: np.ndarray, ys: np.ndarray, values: np.ndarray) -> None:
    """Print ``values`` (``len(ys) x len(xs)``, rows from high to low y) with its axes."""
    print(f"{name}; x: " + " ".join(f"{x:+.3f}" for x in xs))
    for y, row in zip(ys, values, strict=True):
        print(f"  y {y:+.3f} " + " ".join(f"{v:+6.2f}" for v in row))


@th.no_grad()
def backups_at_goal(
    model: ContrastiveTD3, env: gym.Env, goal: np.ndarray, actions: th.Tensor, reward: Callable, n_smoothing: int = 256
) -> tuple[th.Tensor, th.Tensor]:
    """
    The online critic's first Q-net at rest on ``goal`` for each action, and TD3's target for it from there.

    :param model: A loaded ContrastiveTD3 model.
    :param env: A point_mass env (its ``goal_state`` / ``start_state`` reset options place the mass at rest).
    :param goal: The goal state.
    :param actions: ``(N, act_dim)`` actions in ``[-1, 1]``.
    :param reward: The model's reward function of (latents, goal latents).
    :param n_smoothing: Draws of TD3's target policy noise averaged per action.
    :return: ``(q, backup)``, both ``(N,)``
    """
    policy = model.policy
    options = {"goal_state": goal, "start_state": goal}
    at_goal, _ = env.reset(options=options)
    next_observations = []
    for action in actions.numpy():
        env.reset(options=options)
        next_observations.append(env.step(action)[0])
    obs_tensor, _ = policy.obs_to_tensor(at_goal)
    q = policy.critic.q_networks[0](th.cat([policy.encoder(obs_tensor).expand(len(actions), -1), actions], dim=1))
    frames = np.stack([at_goal["desired_goal"]] + [o["observation"] for o in next_observations])
    latents = encode_frames(policy.reward_latents, frames)
    rewards = reward(latents[1:], latents[:1].expand(len(actions), -1))
    next_tensor, _ = policy.obs_to_tensor({key: np.stack([o[key] for o in next_observations]) for key in at_goal})
    next_q = smoothed_target_q(model, policy.encoder_target(next_tensor), n_smoothing)
    return q.squeeze(1), rewards + model.gamma * next_q


@th.no_grad()
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model")
    parser.add_argument("--env", default="PixelGoalPointMass-v0", help="A 2-d (x, y) env: point_mass.")
    parser.add_argument("--goal-x", type=float, required=True)
    parser.add_argument("--goal-y", type=float, required=True)
    parser.add_argument("--half-width", type=float, default=0.05, help="Grid half width (m) around the goal.")
    parser.add_argument("--step", type=float, default=0.01, help="Grid spacing (m).")
    parser.add_argument("--actor", default="saved", choices=ACTORS, help="Actor whose action the critic scores.")
    parser.add_argument("--lattice", type=int, default=21, help="Actions per axis of the backup check at the goal.")
    args = parser.parse_args()
    if args.step <= 0 or args.half_width < 0:
        parser.error(f"--step must be > 0 and --half-width >= 0, got {args.step} and {args.half_width}.")
    if args.lattice < 1:
        parser.error(f"--lattice must be at least 1 action per axis, got {args.lattice}.")

    model, reward_fn, reward, env = load_point_mass_probe(args.model, args.env)
    choose_actor(model, args.actor)
    low, high = stop_lines(env)
    goal = np.array([args.goal_x, args.goal_y])
    if np.any(goal < low) or np.any(goal > high):
        raise SystemExit(f"goal {goal.tolist()} lies outside the stop lines {low.tolist()} to {high.tolist()}.")
    xs = grid_axis(goal[0], args.half_width, args.step, low[0], high[0])
    ys = grid_axis(goal[1], args.half_width, args.step, low[1], high[1])[::-1]
    points = np.array([(x, y) for y in ys for x in xs])

    observations = [env.reset(options={"goal_state": goal, "start_state": p})[0] for p in [goal, *points]]
    latents = encode_frames(model.policy.reward_latents, np.stack([o["observation"] for o in observations]))
    rewards = reward(latents[1:], latents[:1].expand(len(points), -1)).numpy()
    policy = model.policy
    obs_tensor, _ = policy.obs_to_tensor({key: np.stack([o[key] for o in observations[1:]]) for key in observations[0]})
    features = policy.encoder(obs_tensor)
    actions = policy._predict(obs_tensor)
    q_net = policy.critic.q_networks[0]
    q_policy = q_net(th.cat([features, actions], dim=1)).squeeze(1).numpy()
    q_zero = q_net(th.cat([features, th.zeros_like(actions)], dim=1)).squeeze(1).numpy()

    shape = (len(ys), len(xs))
    # float64 before rounding: float32 values round to long decimals in JSON
    grids = {
        name: values.astype(np.float64)
        for name, values in dict(reward=rewards, q_policy_action=q_policy, q_zero_action=q_zero).items()
    }
    for name, values in grids.items():
        print_grid(name, xs, ys, values.reshape(shape))
    at_goal = int(np.argmin(np.linalg.norm(points - goal, axis=1)))
    summary: dict = dict(model=args.model, env=args.env, reward_fn=reward_fn, goal=goal.round(3).tolist())
    for name, values in grids.items():
        peak = int(np.argmax(values))
        summary[name] = dict(
            at_goal=round(float(values[at_goal]), 3),
            peak=round(float(values[peak]), 3),
            peak_at=points[peak].round(3).tolist(),
            peak_distance=round(float(np.linalg.norm(points[peak] - goal)), 3),
        )
    actions_at_goal = actions[at_goal : at_goal + 1]
    actions = actions.numpy().astype(np.float64)
    summary["policy_action_at_goal"] = actions[at_goal].round(3).tolist()
    axis = th.linspace(-1.0, 1.0, args.lattice)
    checked = th.cat([th.zeros(1, 2), actions_at_goal, th.cartesian_prod(axis, axis)])
    q_checked, backup = backups_at_goal(model, env, goal, checked, reward)
    best_q, best_backup = 2 + int(q_checked[2:].argmax()), 2 + int(backup[2:].argmax())
    summary["backup_at_goal"] = dict(
        q_zero_action=round(float(q_checked[0]), 3),
        backup_zero_action=round(float(backup[0]), 3),
        q_policy_action=round(float(q_checked[1]), 3),
        backup_policy_action=round(float(backup[1]), 3),
        q_best_action=checked[best_q].numpy().astype(np.float64).round(2).tolist(),
        q_best=round(float(q_checked[best_q]), 3),
        backup_of_q_best_action=round(float(backup[best_q]), 3),
        backup_best_action=checked[best_backup].numpy().astype(np.float64).round(2).tolist(),
        backup_best=round(float(backup[best_backup]), 3),
        q_of_backup_best_action=round(float(q_checked[best_backup]), 3),
    )
    summary["grid"] = dict(
        x=xs.round(3).tolist(),
        y=ys.round(3).tolist(),
        **{name: values.reshape(shape).round(3).tolist() for name, values in grids.items()},
        policy_action=actions.reshape(*shape, -1).round(2).tolist(),
    )
    print("backup at the goal:", summary["backup_at_goal"])
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
