"""reuse_freed_memory: freed blocks stop faulting, and training stays bitwise the same."""

import json
import platform
import subprocess
import sys

import pytest

from sb3_pixgoal.training.allocator import reuse_freed_memory

# Run in a fresh interpreter: the "before" figures need glibc's default settings, which the call changes for good.
SCRIPT = """
import hashlib, json, resource
import torch as th
from stable_baselines3.common.envs import BitFlippingEnv
from sb3_pixgoal import ContrastiveTD3
from sb3_pixgoal.training.allocator import reuse_freed_memory

th.set_num_threads(1)

def faults_per_block():
    for _ in range(2):  # warm-up: the heap grows to hold a block
        th.empty(2**24).fill_(1.0)  # 64 MiB, above glibc's dynamic mmap threshold (at most 32 MiB)
    faults = []
    for _ in range(5):
        start = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        th.empty(2**24).fill_(1.0)
        faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - start)
    return sorted(faults)[2]  # the median of five blocks: the typical block, not one the heap had to grow for again

def trained_digest():
    env = BitFlippingEnv(n_bits=4, continuous=True, image_obs_space=True)
    policy_kwargs = dict(net_arch=[32, 32], features_extractor_kwargs=dict(features_dim=16, n_filters=(8, 8), strides=(2, 2)))
    model = ContrastiveTD3("MultiInputPolicy", env, policy_kwargs=policy_kwargs, buffer_size=500, learning_starts=20,
                           batch_size=16, seed=3, device="cpu")
    model.learn(50)
    digest = hashlib.sha256()
    for tensor in model.policy.state_dict().values():
        digest.update(tensor.numpy().tobytes())
    return digest.hexdigest()

result = {"faults_before": faults_per_block(), "digest_before": trained_digest()}
result["applied"] = reuse_freed_memory()
result["faults_after"] = faults_per_block()
result["digest_after"] = trained_digest()
print(json.dumps(result))
"""


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt settings are glibc's")
def test_freed_blocks_are_reused_and_training_is_unchanged():
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, check=True, timeout=300)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["applied"] is True
    assert result["faults_before"] > 10_000  # each 64 MiB block faults in its 16,384 pages
    assert result["faults_after"] < result["faults_before"] / 100
    assert result["digest_after"] == result["digest_before"]


@pytest.mark.parametrize("threshold", [0, -1, 2**31])
def test_threshold_outside_a_c_int_is_refused(threshold):
    with pytest.raises(ValueError, match="mallopt takes 1 to"):
        reuse_freed_memory(threshold)
