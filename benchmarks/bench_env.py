"""Agent steps per second of each PixelGoal env: the fast renderer against each task's default renderer.

Both runs use the same env (same physics, action repeat, resets, reward); only the frame source differs:
dm_control's ``physics.render(height, width, camera_id=...)`` through the env's camera for reacher, point_mass and
the RoboYoga walker and quadruped, and gymnasium-robotics' own ``rgb_array`` render (its ``MujocoRenderer`` at the
frame size) for FetchReach. Random actions, resets included; ``--action-repeat`` for the first three envs, the
benchmark's (2, in 500-step episodes) for the pose envs. The last line printed is one JSON object.

    MUJOCO_GL=egl python benchmarks/bench_env.py [--steps 1000] [--image-size 64] [--action-repeat 10]
"""

import argparse
import json
import time

import gymnasium as gym
import numpy as np

import sb3_pixgoal  # noqa: F401  (registers the ids)

ENV_IDS = ("PixelGoalReacher-v0", "PixelGoalPointMass-v0", "PixelGoalFetchReach-v0")
#: Envs timed with their own action repeat and episode length.
POSE_IDS = ("PixelGoalWalkerPose-v0", "PixelGoalQuadrupedPose-v0")


def use_default_renderer(env: gym.Env, image_size: int) -> None:
    """
    Swap the env's frame source for the task's default renderer.

    :param env: A PixelGoal env.
    :param image_size: Frame side.
    """
    base = env.unwrapped
    if hasattr(base, "physics"):  # dm_control, through the camera the fast renderer uses (a free camera: the first)
        camera = base._renderer.camera if isinstance(base._renderer.camera, int) else 0

        def render() -> np.ndarray:
            return base.physics.render(image_size, image_size, camera_id=camera).transpose(2, 0, 1).copy()

    else:  # gymnasium-robotics Fetch
        from gymnasium.envs.mujoco.mujoco_rendering import MujocoRenderer
        from gymnasium_robotics.envs.fetch.fetch_env import DEFAULT_CAMERA_CONFIG

        fetch = base._fetch
        fetch.render_mode = "rgb_array"
        fetch.goal = base._center.copy()  # its render callback places the (here hidden) target marker at the goal
        size = {"width": image_size, "height": image_size}
        fetch.mujoco_renderer = MujocoRenderer(base.model, base.data, DEFAULT_CAMERA_CONFIG, **size)

        def render() -> np.ndarray:
            return fetch.render().transpose(2, 0, 1).copy()

    base._render_frame = render


def steps_per_second(env: gym.Env, steps: int, seed: int = 0) -> float:
    """
    Time ``steps`` random agent steps, resetting at each episode end.

    :param env: The env.
    :param steps: Number of agent steps.
    :param seed: Seed of the first reset and of the action sampler.
    :return: Agent steps per second.
    """
    env.action_space.seed(seed)
    env.reset(seed=seed)
    for _ in range(5):  # warm-up (GL context, caches)
        env.step(env.action_space.sample())
    env.reset()
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=1000, help="agent steps per measurement (Fetch: a fifth)")
    parser.add_argument("--image-size", type=int, default=64)
    parser.add_argument("--action-repeat", type=int, default=10)
    args = parser.parse_args()

    results = {}
    for env_id in ENV_IDS + POSE_IDS:
        steps = args.steps // 5 if "Fetch" in env_id else args.steps
        repeat = {} if env_id in POSE_IDS else dict(action_repeat=args.action_repeat)
        figures = {}
        for renderer in ("fast", "default"):
            env = gym.make(env_id, image_size=args.image_size, **repeat)
            if renderer == "default":
                use_default_renderer(env, args.image_size)
            figures[renderer] = steps_per_second(env, steps)
            env.close()
        results[env_id] = {
            "fast_steps_per_s": round(figures["fast"], 1),
            "default_steps_per_s": round(figures["default"], 1),
            "speedup": round(figures["fast"] / figures["default"], 2),
        }
        print(env_id, results[env_id], flush=True)
    print(json.dumps({"image_size": args.image_size, "action_repeat": args.action_repeat, "envs": results}))


if __name__ == "__main__":
    main()
