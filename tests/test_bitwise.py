"""The shipped reacher config trains bitwise as it did when ``tests/data/bitwise_reacher.json`` was recorded: one
record per setup that CI tests (the newest and the lowest mujoco of the tested range render other frames)."""

import hashlib
import json
from pathlib import Path

import gymnasium as gym
import mujoco
import pytest
import torch as th
from stable_baselines3.common.logger import KVWriter, Logger

from sb3_pixgoal import ContrastiveTD3
from sb3_pixgoal.zoo.config import load_zoo_entry

REFERENCE = Path(__file__).parent / "data" / "bitwise_reacher.json"
# The shipped entry at 36 px and 10-step episodes; a small buffer, 50 random steps, then one update per 2 agent steps
# (the entry's): 300 updates.
OVERRIDES = dict(buffer_size=2000, learning_starts=50, batch_size=32, seed=3)
ENV_OVERRIDES = dict(image_size=36, episode_length=10)
TIMESTEPS = 650


class _TrainRows(KVWriter):
    """Keeps every ``train/`` row the logger writes."""

    def __init__(self) -> None:
        self.rows: list[list[tuple[str, float]]] = []

    def write(self, key_values: dict, key_excluded: dict, step: int = 0) -> None:
        self.rows.append(sorted((k, float(v)) for k, v in key_values.items() if k.startswith("train/")))


def train_digest() -> dict[str, object]:
    """
    :return: The sha256 of the trained policy's state dict and of the logged ``train/`` values, and the torch build,
        CPU kernels and mujoco they were computed with (other ones round or render differently).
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
        "mujoco": mujoco.__version__,
    }


SETUP = ("torch", "cpu_capability", "mujoco")


def test_reacher_config_trains_bitwise_as_recorded():
    digest = train_digest()
    setup = [digest[key] for key in SETUP]
    matching = [record for record in json.loads(REFERENCE.read_text()) if [record[key] for key in SETUP] == setup]
    if not matching:
        pytest.skip(f"no reference recorded with {dict(zip(SETUP, setup, strict=True))}")
    assert digest == matching[0]


if __name__ == "__main__":  # add or replace this setup's record: only from a commit whose training is the one to keep
    digest = train_digest()
    records = [r for r in json.loads(REFERENCE.read_text()) if [r[k] for k in SETUP] != [digest[k] for k in SETUP]]
    REFERENCE.write_text(json.dumps([*records, digest], indent=2) + "\n")
