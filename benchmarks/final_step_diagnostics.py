"""
Why do episodes that reach the goal fail at the final step? Roll a saved model out on the fixed evaluation set and
describe the end of each episode on the hidden true state: does the agent rest just outside the success radius (a
precision limit of the latents) or keep moving through the goal (it cannot see its velocity in one frame)?

Usage: ``python benchmarks/final_step_diagnostics.py MODEL.zip ENV_ID [--n-eval 10] [--last 10] [--actor target]``.
Last line: one JSON object.
"""

import argparse
import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import numpy as np

import sb3_pixgoal  # noqa: F401
from sb3_pixgoal import ContrastiveTD3
from sb3_pixgoal.cli.evaluate import ACTORS, choose_actor
from sb3_pixgoal.common.callbacks import make_eval_pairs, rollout_episode
from sb3_pixgoal.common.encoders import PREVIOUS_FRAME_KEY
from sb3_pixgoal.zoo_config import load_zoo_entry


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model")
    parser.add_argument("env")
    parser.add_argument("--n-eval", type=int, default=10, help="Starts and goals of the evaluation (n x n pairs).")
    parser.add_argument("--seed", type=int, default=1234, help="Seed of the evaluation set (reproduce.py's).")
    parser.add_argument("--last", type=int, default=10, help="Final steps described.")
    parser.add_argument("--actor", default="saved", choices=ACTORS, help="As in `sb3-pixgoal eval --actor`.")
    args = parser.parse_args()

    _, env_kwargs = load_zoo_entry(args.env)
    model = ContrastiveTD3.load(args.model, device="cpu")
    choose_actor(model, args.actor)
    # a model trained with previous_frame=True needs an env that provides that frame
    env_kwargs["previous_frame"] = PREVIOUS_FRAME_KEY in model.observation_space.spaces
    env = StateRecorder(gym.make(args.env, **env_kwargs))
    radius = env.unwrapped.distance_threshold
    episodes = []
    for start, goal in make_eval_pairs(env, args.n_eval, args.n_eval, args.seed):
        rollout_episode(model, env, options={"start_state": start, "goal_state": goal})
        distances_arr, states_arr = np.asarray(env.distances), np.stack(env.states)
        inside = distances_arr < radius
        episodes.append(
            dict(
                goal=np.round(goal, 3).tolist(),
                final=bool(inside[-1]),
                any=bool(inside.any()),
                final_distance=float(distances_arr[-1]),
                # state change per agent step over the last steps: ~0 when the agent rests
                end_speed=float(np.linalg.norm(np.diff(states_arr[-args.last :], axis=0), axis=1).mean()),
                end_distance_std=float(distances_arr[-args.last :].std()),
                entries=int((inside[1:] & ~inside[:-1]).sum() + inside[0]),
            )
        )
    missed = [e for e in episodes if e["any"] and not e["final"]]
    succeeded = [e for e in episodes if e["final"]]

    def mean(rows: list[dict], key: str) -> float | None:
        return float(np.mean([row[key] for row in rows])) if rows else None

    misses_by_goal: dict[str, int] = {}
    for episode in episodes:
        if not episode["final"]:
            misses_by_goal[str(episode["goal"])] = misses_by_goal.get(str(episode["goal"]), 0) + 1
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
    )
    for key, value in summary.items():
        print(f"{key}: {value}")
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
