"""
rl-zoo3 integration: the launcher (``python -m sb3_pixgoal.zoo``, :mod:`~sb3_pixgoal.zoo.launcher`), the reading of
its YAML entries (:mod:`~sb3_pixgoal.zoo.config`) and the Optuna sampler (:mod:`~sb3_pixgoal.zoo.sampler`).
"""

import importlib
from typing import Any

#: Launcher names read from here: the console script's ``main`` and the YAML's ``callback``.
LAUNCHER_NAMES = ("GoalSuccessZooCallback", "main")


def __getattr__(name: str) -> Any:
    # The launcher needs rl-zoo3 (the zoo extra): import it only when one of its names is asked for, so that
    # zoo.config and zoo.sampler work without it.
    if name not in LAUNCHER_NAMES:
        raise AttributeError(f"module 'sb3_pixgoal.zoo' has no attribute {name!r}")
    return getattr(importlib.import_module("sb3_pixgoal.zoo.launcher"), name)
