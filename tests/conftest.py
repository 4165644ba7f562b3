import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest
import torch as th

# Two cores: keep torch from oversubscribing them when pytest-xdist runs two workers.
th.set_num_threads(1)

TINY_POLICY = dict(net_arch=[32, 32], features_extractor_kwargs=dict(features_dim=16, n_filters=(8, 8), strides=(2, 2)))


@pytest.fixture
def tiny_policy_kwargs() -> dict:
    return {key: (dict(value) if isinstance(value, dict) else list(value)) for key, value in TINY_POLICY.items()}
