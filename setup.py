"""The build hook that puts the rl-zoo YAML in the wheel; everything else is declared in setup.cfg.

``zoo_configs/`` at the top of the repository is the YAML's one home. The wheel carries a copy of it as
``sb3_pixgoal/zoo_configs/``, where :func:`sb3_pixgoal.zoo.config.find_zoo_config` looks in an installed package; an
editable install reads the clone's folder instead.
"""

from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

#: The top-level folder that the wheel carries inside the package, under the same name.
ZOO_CONFIGS = "zoo_configs"


class BuildPyWithZooConfigs(build_py):
    """``build_py`` that also copies ``zoo_configs/*.yml`` into ``<build_lib>/sb3_pixgoal/zoo_configs/``."""

    def run(self) -> None:
        super().run()
        if self.editable_mode:
            return
        target = Path(self.build_lib) / "sb3_pixgoal" / ZOO_CONFIGS
        self.mkpath(str(target))
        for source in sorted(Path(ZOO_CONFIGS).glob("*.yml")):
            self.copy_file(str(source), str(target / source.name))


setup(cmdclass={"build_py": BuildPyWithZooConfigs})
