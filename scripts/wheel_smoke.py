"""Run from outside the source tree against the installed wheel: the package data (the zoo YAML included) is there and
learn() runs."""

from pathlib import Path

import gymnasium as gym
import torch as th

import sb3_pixgoal
from sb3_pixgoal import ContrastiveTD3
from sb3_pixgoal.zoo.config import find_zoo_config, load_zoo_entry

th.set_num_threads(1)
assert not (Path(sb3_pixgoal.__file__).parents[1] / "setup.cfg").exists(), f"{sb3_pixgoal.__file__} is a source tree"
print("sb3_pixgoal", sb3_pixgoal.__version__, "from", sb3_pixgoal.__file__)
config = Path(find_zoo_config())
assert config == Path(sb3_pixgoal.__file__).parent / "zoo_configs" / "contrastive_td3.yml", f"{config} is not the wheel's"
print("zoo config", config, sorted(load_zoo_entry("PixelGoalReacher-v0")[0])[:3])
model = ContrastiveTD3("MultiInputPolicy", gym.make("PixelGoalReacher-v0"), learning_starts=100, buffer_size=1000)
model.learn(140)  # one update per 2 agent steps, the default: at steps 102 to 140
assert model._n_updates == 20, model._n_updates
print("learned", model.num_timesteps, "steps,", model._n_updates, "updates")
