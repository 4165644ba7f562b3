"""Offline datasets of rendered episodes with their true states: one ``.npz``, shared by pretraining and baselines.

Keys (``E`` episodes of ``T`` steps, frames ``(C, H, W)``, actions of size ``A``, states of size ``S``):

- ``frames`` uint8 ``(E, T + 1, C, H, W)``: observations ``o_0 .. o_T`` of each episode
- ``actions`` float32 ``(E, T, A)``: action ``a_t`` taken from ``o_t`` to ``o_{t+1}``
- ``states`` float32 ``(E, T + 1, S)``: true states of the frames (``info["state"]``)
- ``goal_frames`` uint8 ``(E, C, H, W)`` and ``goal_states`` float32 ``(E, S)``: each episode's goal
- ``env_id`` (0-d string array), ``image_size`` and ``action_repeat`` (0-d int arrays)
"""

import zipfile
import zlib
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

ARRAY_KEYS: dict[str, tuple[type, int]] = {
    "frames": (np.uint8, 5),
    "actions": (np.float32, 3),
    "states": (np.float32, 3),
    "goal_frames": (np.uint8, 4),
    "goal_states": (np.float32, 2),
}
META_KEYS: dict[str, type] = {"env_id": str, "image_size": int, "action_repeat": int}

#: ``policy(obs) -> action`` for one (unbatched) observation dict.
PolicyFn = Callable[[dict[str, np.ndarray]], np.ndarray]


def validate_dataset(data: dict[str, Any]) -> None:
    """
    Check that ``data`` follows the dataset format (keys, dtypes, ranks and consistent shapes).

    :param data: Arrays (and metadata) by key.
    :raises ValueError: Naming the first problem found.
    """
    missing = [key for key in [*ARRAY_KEYS, *META_KEYS] if key not in data]
    if missing:
        raise ValueError(f"Dataset is missing keys {missing}; expected {[*ARRAY_KEYS, *META_KEYS]}.")
    for key, (dtype, ndim) in ARRAY_KEYS.items():
        array = data[key]
        if not isinstance(array, np.ndarray) or array.dtype != dtype or array.ndim != ndim:
            got = f"{array.dtype} array of shape {array.shape}" if isinstance(array, np.ndarray) else type(array).__name__
            raise ValueError(f"Dataset key {key!r} must be a {np.dtype(dtype)} array with {ndim} dims, got {got}.")
    frames, actions, states = data["frames"], data["actions"], data["states"]
    n_episodes, n_frames = frames.shape[:2]
    expected = {
        "actions": (n_episodes, n_frames - 1),
        "states": (n_episodes, n_frames),
        "goal_frames": (n_episodes,),
        "goal_states": (n_episodes,),
    }
    for key, leading in expected.items():
        if data[key].shape[: len(leading)] != leading:
            raise ValueError(
                f"Dataset key {key!r} has shape {data[key].shape}, but frames {frames.shape} imply leading dims {leading} "
                "(E episodes, T steps, T + 1 frames)."
            )
    if data["goal_frames"].shape[1:] != frames.shape[2:]:
        raise ValueError(f"goal_frames {data['goal_frames'].shape} and frames {frames.shape} hold frames of different shapes.")
    if data["goal_states"].shape[1:] != states.shape[2:]:
        raise ValueError(f"goal_states {data['goal_states'].shape} and states {states.shape} have different state sizes.")
    if n_frames < 2 or actions.shape[2] < 1:
        raise ValueError(f"Dataset needs episodes of at least one step, got frames {frames.shape}, actions {actions.shape}.")
    image_size = int(data["image_size"])
    if frames.shape[-2:] != (image_size, image_size):
        raise ValueError(f"image_size={image_size} does not match frames of shape {frames.shape}.")


def save_dataset(path: str, **arrays: Any) -> None:
    """
    Validate and write a dataset (compressed ``.npz``; rendered frames compress well).

    :param path: Output file.
    :param arrays: The keys of the format; ``env_id``, ``image_size`` and ``action_repeat`` may be Python scalars.
    """
    data = dict(arrays)
    for key, kind in META_KEYS.items():
        if key in data:
            data[key] = np.array(kind(np.asarray(data[key]).item()))
    validate_dataset(data)
    np.savez_compressed(path, **data)


def load_dataset(path: str) -> dict[str, Any]:
    """
    Read and validate a dataset written by :func:`save_dataset`.

    :param path: The ``.npz`` file.
    :return: The arrays by key; ``env_id`` as ``str``, ``image_size`` and ``action_repeat`` as ``int``.
    :raises ValueError: If the file is not a whole ``.npz`` (cut short by a kill or a full disk, or another file).
    """
    try:
        with np.load(path, allow_pickle=False) as file:
            data: dict[str, Any] = {key: file[key] for key in file.files}
    except (zipfile.BadZipFile, zlib.error, EOFError, ValueError) as error:  # numpy reads a cut-off zip as these
        raise ValueError(
            f"{path} is not a whole dataset .npz ({type(error).__name__}: {error}; cut short, or another file): "
            "collect it again with `sb3-pixgoal collect`."
        ) from None
    validate_dataset(data)
    for key, kind in META_KEYS.items():
        data[key] = kind(data[key].item())
    return data


def collect_dataset(
    env: gym.Env, n_episodes: int, policy: PolicyFn | None = None, seed: int = 0, progress_bar: bool = True
) -> dict[str, Any]:
    """
    Roll out ``n_episodes`` episodes and record frames, actions and true states in the dataset format.

    :param env: A pixel goal env (truncate-only episodes of one fixed length).
    :param n_episodes: Number of episodes.
    :param policy: Maps one observation dict to an action; None samples uniformly random actions.
    :param seed: Episode ``e`` is reset with ``seed + e`` (and the action space is seeded with ``seed``).
    :param progress_bar: Show a tqdm bar over episodes.
    :return: The dataset, ready for :func:`save_dataset`.
    """
    env.action_space.seed(seed)
    episodes: dict[str, list[np.ndarray]] = {key: [] for key in ARRAY_KEYS}
    for episode in tqdm(range(n_episodes), desc="collect", unit="episode", disable=not progress_bar):
        obs, info = env.reset(seed=seed + episode)
        frames, states, actions = [obs["observation"]], [info["state"]], []
        done = False
        while not done:
            action = env.action_space.sample() if policy is None else np.asarray(policy(obs))
            obs, _, terminated, truncated, info = env.step(action)
            frames.append(obs["observation"])
            states.append(info["state"])
            actions.append(action)
            done = terminated or truncated
        episodes["frames"].append(np.stack(frames))
        episodes["states"].append(np.stack(states))
        episodes["actions"].append(np.stack(actions))
        episodes["goal_frames"].append(obs["desired_goal"])
        episodes["goal_states"].append(info["goal_state"])
    data: dict[str, Any] = {key: np.stack(values).astype(ARRAY_KEYS[key][0]) for key, values in episodes.items()}
    unwrapped = env.unwrapped
    data.update(
        env_id=env.spec.id if env.spec is not None else type(unwrapped).__name__,
        image_size=int(getattr(unwrapped, "image_size", data["frames"].shape[-1])),
        action_repeat=int(getattr(unwrapped, "action_repeat", 1)),
    )
    return data
