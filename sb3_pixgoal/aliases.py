"""
The import paths of modules before 1.0, kept as aliases of their new homes: pickles (saved models and buffers) and
scripts that name the old path still import. ``sb3_pixgoal/__init__.py`` installs the finder.
"""

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
from types import ModuleType

#: Old module path -> its new home.
MOVED = {
    "sb3_pixgoal.common.buffers": "sb3_pixgoal.her.buffers",
    "sb3_pixgoal.common.labellers": "sb3_pixgoal.her.labellers",
    "sb3_pixgoal.common.rewards": "sb3_pixgoal.her.rewards",
    "sb3_pixgoal.common.training": "sb3_pixgoal.training.run",
    "sb3_pixgoal.common.checkpoints": "sb3_pixgoal.training.checkpoints",
    "sb3_pixgoal.common.callbacks": "sb3_pixgoal.training.callbacks",
    "sb3_pixgoal.common.eval_sets": "sb3_pixgoal.training.eval_sets",
    "sb3_pixgoal.common.allocator": "sb3_pixgoal.training.allocator",
    "sb3_pixgoal.common.run_lock": "sb3_pixgoal.training.run_lock",
    "sb3_pixgoal.common.run_logs": "sb3_pixgoal.training.run_logs",
    "sb3_pixgoal.common.curriculum": "sb3_pixgoal.training.curriculum",
    "sb3_pixgoal.common.goal_selection": "sb3_pixgoal.common.goal_subsets",
    "sb3_pixgoal.common.statistics": "sb3_pixgoal.cli.statistics",
    "sb3_pixgoal.zoo_config": "sb3_pixgoal.zoo.config",
    "sb3_pixgoal.zoo_sampler": "sb3_pixgoal.zoo.sampler",
}


class MovedModuleFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Imports an old module path as the module at its new home (the same module object)."""

    def find_spec(self, fullname: str, path: object = None, target: object = None) -> importlib.machinery.ModuleSpec | None:
        return importlib.util.spec_from_loader(fullname, self) if fullname in MOVED else None

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        return importlib.import_module(MOVED[spec.name])

    def exec_module(self, module: ModuleType) -> None:
        pass  # already executed at its new home


def install() -> None:
    """Put the finder first in ``sys.meta_path``, once."""
    if not any(isinstance(finder, MovedModuleFinder) for finder in sys.meta_path):
        sys.meta_path.insert(0, MovedModuleFinder())  # before any finder that still sees an old file
