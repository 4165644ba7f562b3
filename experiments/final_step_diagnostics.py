"""
Why do episodes that reach the goal fail at the final step? Roll a saved model out on the fixed evaluation set and
describe the end of each episode on the hidden true state: does the agent rest just outside the success radius (a
precision limit of the latents) or keep moving through the goal (it cannot see its velocity in one frame)?

With ``--start-at-goal`` every episode starts at rest on its goal instead (one episode per goal): a policy that
knows where the goal is stays there, one that misplaces it leaves for its resting point.

Usage: ``python experiments/final_step_diagnostics.py MODEL.zip ENV_ID [--n-eval 10] [--last 10] [--actor target]
[--start-at-goal]``. Last line: one JSON object.
"""

import argparse
import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import numpy as np
import torch as th

# Beside this script: the env a model that takes the previous frame needs.
from previous_frame import takes_previous_frame, with_previous_frame

import sb3_pixgoal  # noqa: F401
from sb3_pixgoal import ContrastiveTD3
from sb3_pixgoal.cli.evaluate import ACTORS, choose_actor
from sb3_pixgoal.training.callbacks import rollout_episode
from sb3_pixgoal.training.eval_sets import make_eval_pairs
from sb3_pixgoal.zoo.config import load_zoo_entry


class StateRecorder(gym.Wrapper):
    """Keep the true-state ``distance`` and ``state`` of every step since the last reset."""

    def reset(self, **kwargs):  # type: ignore[override]
        self.distances: list[float] = []
        self.states: list[np.ndarray] = []
        return super().reset(**kwargs)

    def step(self, action):  # type: ignore[override]
        result = super().step(action)
        self.distances.append(result[4]["distance"])
        self.states.append(np.asarray(result[4]["state"], dtype=np.float64))
        return result


@th.no_grad()
def smoothed_target_q(model: ContrastiveTD3, next_features: th.Tensor, n_smoothing: int = 256) -> th.Tensor:
    """
    The target-critic term of TD3's target for each next state: the minimum over the target critics (two for TD3,
    ``n_critics`` in general) at the target actor's action plus TD3's clipped smoothing noise, averaged over
    ``n_smoothing`` seeded draws.

    :param model: A loaded ContrastiveTD3 model.
    :param next_features: ``(N, d)`` target-encoder features of the next observations.
    :param n_smoothing: Draws of the smoothing noise per next state.
    :return: ``(N,)`` values; TD3's target is the reward plus gamma times them.
    """
    policy = model.policy
    next_actions = policy.actor_target.mu(next_features)
    generator = th.Generator().manual_seed(0)
    noise = th.randn(n_smoothing, *next_actions.shape, generator=generator) * model.target_policy_noise
    smoothed = (next_actions + noise.clamp(-model.target_noise_clip, model.target_noise_clip)).clamp(-1.0, 1.0)
    q_input = th.cat([next_features.expand(n_smoothing, -1, -1), smoothed], dim=2).flatten(0, 1)
    next_q = th.cat([q_net(q_input) for q_net in policy.critic_target.q_networks], dim=1).min(dim=1).values
    return next_q.view(n_smoothing, -1).mean(dim=0)


@th.no_grad()
def critic_at(
    model: ContrastiveTD3, observation: dict[str, np.ndarray], grid: int = 21, n_smoothing: int = 256
) -> dict[str, float | list]:
    """
    The online critic's first Q-net on one observation: for no action, for the acting actor's and for the best of a
    ``grid`` x ``grid`` lattice of actions (2-d action spaces). At rest on the goal, a critic that places the goal
    right scores no action about as high as any.

    :param model: A loaded ContrastiveTD3 model.
    :param observation: One observation dict, as the env returns it.
    :param grid: Actions per axis of the lattice.
    :param n_smoothing: Draws of TD3's target policy noise averaged in ``q_target_smoothed``.
    :return: The Q values, the acting actor's action and the lattice's best action; the target critic at the target
        actor's action without (``q_target_no_noise``) and with the smoothing noise (``q_target_smoothed``), and
        ``td_target_rest``, TD3's target for no action on the goal (0 reward, the same next state).
    """
    policy = model.policy
    obs_tensor, _ = policy.obs_to_tensor(observation)
    features = policy.encoder(obs_tensor)
    n_actions = model.action_space.shape[0]
    actions = {"zero": th.zeros(1, n_actions), "policy": policy._predict(obs_tensor)}
    if n_actions == 2:
        axis = th.linspace(-1.0, 1.0, grid)
        actions["lattice"] = th.cartesian_prod(axis, axis)
    q = {
        name: policy.critic.q_networks[0](th.cat([features.expand(len(a), -1), a], dim=1)).squeeze(1)
        for name, a in actions.items()
    }
    out: dict[str, float | list] = dict(q_zero_action=float(q["zero"][0]), q_policy_action=float(q["policy"][0]))
    out["policy_action"] = np.round(actions["policy"][0].numpy(), 3).tolist()
    if "lattice" in q:
        best = int(q["lattice"].argmax())
        out.update(q_best_lattice_action=float(q["lattice"][best]), best_lattice_action=actions["lattice"][best].tolist())
    # TD3's target for no action at rest on the goal: the reward is 0 and the next state is this one, so it is gamma
    # times the twin-min target critic at the target actor's action plus the smoothing noise training draws.
    target_features = policy.encoder_target(obs_tensor)
    q_input = th.cat([target_features, policy.actor_target.mu(target_features)], dim=1)
    q_target_no_noise = th.cat([q_net(q_input) for q_net in policy.critic_target.q_networks], dim=1).min()
    out.update(
        q_target_no_noise=float(q_target_no_noise),
        q_target_smoothed=float(smoothed_target_q(model, target_features, n_smoothing)[0]),
    )
    out["td_target_rest"] = model.gamma * out["q_target_smoothed"]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model")
    parser.add_argument("env")
    parser.add_argument("--n-eval", type=int, default=10, help="Starts and goals of the evaluation (n x n pairs).")
    parser.add_argument("--seed", type=int, default=1234, help="Seed of the evaluation set (reproduce.py's).")
    parser.add_argument("--last", type=int, default=10, help="Final steps described.")
    parser.add_argument("--actor", default="saved", choices=ACTORS, help="As in `sb3-pixgoal eval --actor`.")
    parser.add_argument("--start-at-goal", action="store_true", help="Start each goal's one episode at the goal.")
    args = parser.parse_args()

    _, env_kwargs = load_zoo_entry(args.env)
    model = ContrastiveTD3.load(args.model, device="cpu")
    choose_actor(model, args.actor)
    env = StateRecorder(with_previous_frame(gym.make(args.env, **env_kwargs), takes_previous_frame(model)))
    radius = env.unwrapped.distance_threshold
    episodes = []
    if args.start_at_goal:
        # the goals come first and the starts draw their own seeds: one start gives the same goals
        pairs = [(goal, goal) for _, goal in make_eval_pairs(env, args.seed, "paper", n_starts=1, n_goals=args.n_eval)]
    else:
        pairs = make_eval_pairs(env, args.seed, "paper", n_starts=args.n_eval, n_goals=args.n_eval)
    for start, goal in pairs:
        observations, _ = rollout_episode(model, env, options={"start_state": start, "goal_state": goal})
        distances_arr, states_arr = np.asarray(env.distances), np.stack(env.states)
        inside = distances_arr < radius
        episodes.append(
            dict(
                goal=np.round(goal, 3).tolist(),
                final=bool(inside[-1]),
                any=bool(inside.any()),
                final_distance=float(distances_arr[-1]),
                final_state=states_arr[-1].tolist(),
                # state change per agent step over the last steps: ~0 when the agent rests
                end_speed=float(np.linalg.norm(np.diff(states_arr[-args.last :], axis=0), axis=1).mean()),
                end_distance_std=float(distances_arr[-args.last :].std()),
                entries=int((inside[1:] & ~inside[:-1]).sum() + inside[0]),
            )
        )
        if args.start_at_goal:
            episodes[-1]["critic_at_goal"] = critic_at(model, observations[0])
    missed = [e for e in episodes if e["any"] and not e["final"]]
    succeeded = [e for e in episodes if e["final"]]

    def mean(rows: list[dict], key: str) -> float | None:
        return float(np.mean([row[key] for row in rows])) if rows else None

    misses_by_goal: dict[str, int] = {}
    end_states_of_misses: dict[str, list[list[float]]] = {}
    for episode in episodes:
        if not episode["final"]:
            misses_by_goal[str(episode["goal"])] = misses_by_goal.get(str(episode["goal"]), 0) + 1
            end_states_of_misses.setdefault(str(episode["goal"]), []).append(episode["final_state"])
    summary = dict(
        env=args.env,
        model=args.model,
        actor=args.actor,
        success_radius=radius,
        n_episodes=len(episodes),
        success_rate=mean(episodes, "final"),
        success_any=mean(episodes, "any"),
        reached_then_left=len(missed),
        never_reached=sum(not e["any"] for e in episodes),
        final_distance_of_misses=mean([e for e in episodes if not e["final"]], "final_distance"),
        end_speed_of_successes=mean(succeeded, "end_speed"),
        end_speed_of_reached_then_left=mean(missed, "end_speed"),
        entries_into_radius_of_reached_then_left=mean(missed, "entries"),
        end_distance_std_of_reached_then_left=mean(missed, "end_distance_std"),
        misses_by_goal=misses_by_goal,
        # where the misses of each goal end: one point for a learnt resting place, a spread for an oscillation
        mean_end_state_of_misses={
            goal: np.round(np.mean(ends, axis=0), 4).tolist() for goal, ends in end_states_of_misses.items()
        },
        start_at_goal=args.start_at_goal,
    )
    if args.start_at_goal:
        summary["critic_at_goal"] = {str(e["goal"]): dict(left=not e["final"], **e["critic_at_goal"]) for e in episodes}
    for key, value in summary.items():
        print(f"{key}: {value}")
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
