"""Write docs/_static/<env>_pairs.png: goal | observation pairs of each env at 64x64, upscaled 4x.

MUJOCO_GL=egl python benchmarks/make_env_images.py
"""

import os

import cv2
import gymnasium as gym
import numpy as np

import sb3_pixgoal  # noqa: F401  (registers the ids)

IMAGES = {
    "PixelGoalReacher-v0": "reacher_pairs.png",
    "PixelGoalPointMass-v0": "point_mass_pairs.png",
    "PixelGoalFetchReach-v0": "fetch_reach_pairs.png",
}


def pairs_image(env_id: str, n_pairs: int = 4, image_size: int = 64, scale: int = 4) -> np.ndarray:
    """
    Rows of (goal | observation) after seeded resets, separated by white lines.

    :param env_id: The env id.
    :param n_pairs: Number of rows.
    :param image_size: Frame side.
    :param scale: Nearest-neighbour upscaling factor (pixels stay visible).
    :return: A BGR image for ``cv2.imwrite``.
    """
    env = gym.make(env_id, image_size=image_size)
    rows = []
    for seed in range(n_pairs):
        obs, _ = env.reset(seed=seed)
        gap = np.full((3, image_size, 2), 255, np.uint8)
        rows.append(np.concatenate([obs["desired_goal"], gap, obs["observation"]], axis=2))
        rows.append(np.full((3, 2, rows[-1].shape[2]), 255, np.uint8))
    env.close()
    image = np.concatenate(rows[:-1], axis=1).transpose(1, 2, 0)[:, :, ::-1]
    return cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)


def main() -> None:
    out_dir = os.path.join(os.path.dirname(__file__), "..", "docs", "_static")
    os.makedirs(out_dir, exist_ok=True)
    for env_id, name in IMAGES.items():
        path = os.path.join(out_dir, name)
        cv2.imwrite(path, pairs_image(env_id))
        print("wrote", os.path.normpath(path))


if __name__ == "__main__":
    main()
