"""The shipped reacher config trains bitwise as it did when ``tests/data/bitwise_reacher.json`` was recorded."""

import hashlib
import json
from pathlib import Path

import gymnasium as gym
import pytest
import torch as th
from stable_baselines3.common.logger import KVWriter, Logger

from sb3_pixgoal import ContrastiveTD3
from sb3_pixgoal.zoo.config import load_zoo_entry

REFERENCE = Path(__file__).parent / "data" / "bitwise_reacher.json"
# The shipped entry at 36 px and 10-step episodes; a small buffer, 300 updates after 50 random steps.
OVERRIDES = dict(buffer_size=2000, learning_starts=50, batch_size=32, seed=3)
ENV_OVERRIDES = dict(image_size=36, episode_length=10)
TIMESTEPS = 350


class _TrainRows(KVWriter):
    """Keeps every ``train/`` row the logger writes."""

    def __init__(self) -> None:
        self.rows: list[list[tuple[str, float]]] = []

    def write(self, key_values: dict, key_excluded: dict, step: int = 0) -> None:
        self.rows.append(sorted((k, float(v)) for k, v in key_values.items() if k.startswith("train/")))


def train_digest() -> dict[str, object]:
    """
    :return: The sha256 of the trained policy's state dict and of the logged ``train/`` values, and the torch build
        and CPU kernels they were computed with (other ones round differently).
    """
    kwargs, env_kwargs = load_zoo_entry("PixelGoalReacher-v0")
    kwargs = kwargs | OVERRIDES
    env = gym.make("PixelGoalReacher-v0", **(env_kwargs | ENV_OVERRIDES))
    threads = th.get_num_threads()
    th.set_num_threads(1)
    try:
        model = ContrastiveTD3("MultiInputPolicy", env, **kwargs)
        rows = _TrainRows()
        model.set_logger(Logger(None, [rows]))
        model.learn(TIMESTEPS, log_interval=1)
    finally:
        th.set_num_threads(threads)
    params = hashlib.sha256()
    for name, tensor in model.policy.state_dict().items():
        params.update(name.encode())
        params.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return {
        "params_sha256": params.hexdigest(),
        "train_logs_sha256": hashlib.sha256(json.dumps(rows.rows).encode()).hexdigest(),
        "n_updates": model._n_updates,
        "torch": th.__version__,
        "cpu_capability": th.backends.cpu.get_cpu_capability(),
    }


def test_reacher_config_trains_bitwise_as_recorded():
    reference = json.loads(REFERENCE.read_text())
    digest = train_digest()
    if (digest["torch"], digest["cpu_capability"]) != (reference["torch"], reference["cpu_capability"]):
        pytest.skip(f"reference recorded with torch {reference['torch']} on {reference['cpu_capability']} kernels")
    assert digest == reference


if __name__ == "__main__":  # record the reference: only from a commit whose training is the one to keep
    REFERENCE.write_text(json.dumps(train_digest(), indent=2) + "\n")
