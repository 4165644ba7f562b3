"""
Does a policy reach its pose goals, or only the benchmark's success check? The lexa-benchmark README warns that the
check has false positives that an agent trained on it can exploit. Roll a saved policy out from the benchmark
protocol's test starts to each goal, and draw every episode that the check counts as a success at its final step: its
goal frame beside its final state, rendered the way goal frames are (the state set at rest).

Usage: ``python experiments/pose_success_frames.py MODEL.zip ENV_ID --output FRAMES.png [--algo td3]
[--n-starts 10] [--env-kwargs JSON]``. A true-state control's policy (``--algo td3``) acts on the env observed
through its true state. Last line: one JSON object with the successes' goals and joint errors.
"""

import argparse
import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import torch as th

import sb3_pixgoal  # noqa: F401
from sb3_pixgoal.cli.common import load_model, make_env
from sb3_pixgoal.cli.evaluate import make_eval_env
from sb3_pixgoal.envs.true_state import observes_true_state
from sb3_pixgoal.training.callbacks import evaluate_goal_success
from sb3_pixgoal.training.eval_sets import make_eval_pairs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model")
    parser.add_argument("env")
    parser.add_argument("--output", required=True, help="PNG of the successes' goal and final frames.")
    parser.add_argument("--algo", default="contrastive_td3")
    parser.add_argument("--eval-set", default="test")
    parser.add_argument("--n-starts", type=int, default=10)
    parser.add_argument("--n-parallel", type=int, default=10, help="Episodes in lockstep.")
    parser.add_argument("--env-kwargs", default="{}", help="JSON keyword arguments of the env (a run's env_kwargs).")
    args = parser.parse_args()

    th.set_num_threads(1)
    env_kwargs = json.loads(args.env_kwargs)
    model = load_model(args.model, args.algo)
    state = observes_true_state(model.observation_space)
    envs = [make_eval_env(args.env, state, **env_kwargs) for _ in range(args.n_parallel)]
    renderer = make_env(args.env, **env_kwargs)
    base = renderer.unwrapped
    names = list(base.benchmark_goal_names)
    pairs = make_eval_pairs(base, args.eval_set, "benchmark", n_starts=args.n_starts)
    ends = evaluate_goal_success(model, envs, pairs, keep_final_states=True)["final_states"]
    goals = np.stack([goal for _, goal in pairs])
    errors = base.compute_distance(ends, goals)
    success = base.compute_success(ends, goals)
    goal_index = [int(np.flatnonzero(np.isclose(base.benchmark_goals, goal).all(axis=1))[0]) for goal in goals]

    shown = np.flatnonzero(success)
    fig, axes = plt.subplots(2, max(len(shown), 1), figsize=(1.6 * max(len(shown), 1), 3.6), squeeze=False)
    for column, episode in enumerate(shown):
        obs, _ = renderer.reset(options={"start_state": ends[episode], "goal_state": goals[episode]})
        for row, (key, label) in enumerate((("desired_goal", "goal"), ("observation", "final"))):
            axes[row, column].imshow(obs[key].transpose(1, 2, 0))
            axes[row, column].set_xticks([])
            axes[row, column].set_yticks([])
            if column == 0:
                axes[row, column].set_ylabel(label)
        axes[0, column].set_title(f"{names[goal_index[episode]]}\nerror {errors[episode]:.2f}", fontsize=7)
    fig.tight_layout()
    fig.savefig(args.output, dpi=120)
    result = dict(
        model=args.model,
        env=args.env,
        n_episodes=len(pairs),
        n_success=int(success.sum()),
        successes=[dict(goal=names[goal_index[i]], error=round(float(errors[i]), 3)) for i in shown],
        output=args.output,
    )
    print(json.dumps(result))


if __name__ == "__main__":
    main()
