"""A checkpoint written by sb3_pixgoal 0.1.0 (module paths before 1.0, a buffer without a labeller) resumes."""

import importlib
import shutil
import sys
from pathlib import Path

import pytest
from stable_baselines3.common.envs import BitFlippingEnv

from sb3_pixgoal import ContrastiveTD3
from sb3_pixgoal.contrastive_td3.compat import OLD_MODULE_PATHS, old_module_paths
from sb3_pixgoal.diagnostics.saturation import SaturationMonitor
from sb3_pixgoal.her import EncoderHerReplayBuffer, LatentRewardLabeller
from sb3_pixgoal.training.checkpoints import load_latest_checkpoint

# Written by 0.1.0: ContrastiveTD3 on BitFlippingEnv(n_bits=4, continuous=True, image_obs_space=True), 40 steps,
# reward_fn="cosine_sparse", reward_eps=0.9, AtomicCheckpointCallback(save_freq=40, run_id="old-run").
OLD = Path(__file__).parent / "data" / "checkpoint_0.1.0"


def test_a_0_1_0_checkpoint_resumes(tmp_path):
    folder = shutil.copytree(OLD, tmp_path / "checkpoints")
    env = BitFlippingEnv(n_bits=4, continuous=True, image_obs_space=True)
    model = load_latest_checkpoint(str(folder), env, ContrastiveTD3, device="cpu", run_id="old-run")
    assert model.num_timesteps == 40 and model._n_updates == 20
    # Its algorithm attributes that are policy options now have moved into policy_kwargs.
    assert not {"augmentation_pad", "encoder_learning_rate", "contrastive_learning_rate"} & vars(model).keys()
    assert model.policy.encoder.augmentation_pad == 2 and model.policy.contrastive_lr == 1e-3
    assert model.pre_tanh_coef == 0.0  # it trained without the penalty, which 0.1.0 did not have
    buffer = model.replay_buffer
    assert isinstance(buffer, EncoderHerReplayBuffer) and buffer.size() == 40
    assert isinstance(buffer.labeller, LatentRewardLabeller) and buffer.labeller.reward_fn.keywords == {"eps": 0.9}
    assert buffer.labeller.reward_latents == model.policy.reward_latents  # re-attached by load_replay_buffer
    model.learn(20, reset_num_timesteps=False)
    assert model.num_timesteps == 60 and model._n_updates == 40


def test_old_module_paths_import_only_on_load():
    # The paths that saved files name resolve to their new homes inside a load, and nowhere else
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("sb3_pixgoal.common.buffers")
    with old_module_paths():
        assert importlib.import_module("sb3_pixgoal.common.buffers") is importlib.import_module("sb3_pixgoal.her.buffers")
        assert importlib.import_module("sb3_pixgoal.common.saturation").SaturationMonitor is SaturationMonitor
        with pytest.raises(ModuleNotFoundError):
            importlib.import_module("sb3_pixgoal.common.checkpoints")  # moved, but no saved file names it
    assert not set(OLD_MODULE_PATHS) & sys.modules.keys()
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("sb3_pixgoal.common.saturation")
