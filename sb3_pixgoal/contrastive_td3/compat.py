"""
How files saved by earlier versions load today, all in one place and used on load only: the module paths their
pickles name, the options a model kept as attributes before 1.0, and the attributes an older replay buffer lacks.

:meth:`ContrastiveTD3.load <sb3_pixgoal.ContrastiveTD3.load>` and
:meth:`~sb3_pixgoal.ContrastiveTD3.load_replay_buffer` apply it; nothing else imports the old module paths.
"""

import contextlib
import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
from collections.abc import Iterator
from types import ModuleType
from typing import Any

from sb3_pixgoal.contrastive_td3.policies import ENCODER_OPTIONS, FORMER_ARGUMENTS
from sb3_pixgoal.her.buffers import EncoderHerReplayBuffer
from sb3_pixgoal.her.goal_mix import GoalMix
from sb3_pixgoal.her.labellers import make_labeller

#: The module paths that saved files name, and their homes now: the only ones kept.
OLD_MODULE_PATHS = {
    "sb3_pixgoal.common.buffers": "sb3_pixgoal.her.buffers",  # 0.1.0 models and replay buffers
    "sb3_pixgoal.common.rewards": "sb3_pixgoal.her.rewards",  # 0.1.0 replay buffers (their reward functions)
    "sb3_pixgoal.common.saturation": "sb3_pixgoal.diagnostics.saturation",  # 0.1.0 and 1.0.0 models
}
#: Attributes of replay buffers pickled before the labeller held the reward: dropped, the labeller is rebuilt.
FORMER_BUFFER_ATTRIBUTES = ("last_reward_stats", "_last_rewards", "encode_fn", "_latent_reward", "decision_threshold")
#: Attributes added to the buffer since 0.1.0, with the value that reproduces what an older buffer did.
BUFFER_DEFAULTS = {
    "distance_fn": None,  # the L2 distance below distance_threshold
    "success_fn": None,
    "distance_scale": None,
    "n_steps": 1,  # one-step targets
    "gamma": 0.99,
}


class OldModulePathFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Imports an old module path of :data:`OLD_MODULE_PATHS` as the module at its new home (the same object)."""

    def find_spec(self, fullname: str, path: object = None, target: object = None) -> importlib.machinery.ModuleSpec | None:
        return importlib.util.spec_from_loader(fullname, self) if fullname in OLD_MODULE_PATHS else None

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        return importlib.import_module(OLD_MODULE_PATHS[spec.name])

    def exec_module(self, module: ModuleType) -> None:
        pass  # already executed at its new home


@contextlib.contextmanager
def old_module_paths() -> Iterator[None]:
    """Within the block, the old module paths import (as pickles name them); after it, they are gone again."""
    finder = OldModulePathFinder()
    sys.meta_path.insert(0, finder)
    try:
        yield
    finally:
        sys.meta_path.remove(finder)
        for name in OLD_MODULE_PATHS:
            sys.modules.pop(name, None)


def adopt_saved_options(attributes: dict[str, Any]) -> None:
    """
    Move the options that a model saved before 1.0 keeps as attributes into its ``policy_kwargs``, their home now, so
    that it loads, predicts and resumes as it did. A model saved since has none of them and is left as it is.

    :param attributes: The model's ``__dict__`` after SB3's ``load`` restored the saved data into it, before
        ``_setup_model`` builds the policy from it.
    :raises ValueError: If the model weighted its contrastive loss other than by 1 (``contrastive_coef``, no longer an
        option).
    """
    if not attributes.keys() & {*FORMER_ARGUMENTS, "contrastive_coef"}:
        return
    policy_kwargs = attributes["policy_kwargs"] = dict(attributes.get("policy_kwargs") or {})
    extractor_kwargs = dict(policy_kwargs.get("features_extractor_kwargs") or {})
    for name, option in FORMER_ARGUMENTS.items():
        if name in attributes:  # the saved policy_kwargs may hold it already (augmentation_pad does)
            (extractor_kwargs if option in ENCODER_OPTIONS else policy_kwargs).setdefault(option, attributes.pop(name))
    if extractor_kwargs:
        policy_kwargs["features_extractor_kwargs"] = extractor_kwargs
    if attributes.pop("contrastive_coef", 1.0) != 1.0:
        raise ValueError(
            "This model weighted its contrastive loss by contrastive_coef != 1, which ContrastiveTD3 no longer takes: "
            "load it with sb3_pixgoal 0.1.0 to resume it."
        )


def upgrade_replay_buffer(buffer: object) -> None:
    """
    Give an :class:`~sb3_pixgoal.EncoderHerReplayBuffer` unpickled from an earlier version what this one reads: the
    labeller (built from its ``reward_fn`` and ``reward_eps``), the env's success options unset, HER's future goals
    and one-step returns. Any other buffer, and one pickled by this version, is left as it is.

    :param buffer: The buffer just unpickled.
    """
    if not isinstance(buffer, EncoderHerReplayBuffer):
        return
    state = buffer.__dict__
    for name in FORMER_BUFFER_ATTRIBUTES:
        state.pop(name, None)
    if "labeller" not in state:
        state["labeller"] = make_labeller(state["reward_fn"], state["reward_eps"])
    for name, value in BUFFER_DEFAULTS.items():
        state.setdefault(name, value)
    state.setdefault("goal_mix", GoalMix())
