"""The sdist and wheel as ``python -m build`` makes them: the rl-zoo YAML of ``zoo_configs/`` inside, and found there."""

import os
import shutil
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest

import sb3_pixgoal

REPO_ROOT = Path(sb3_pixgoal.__file__).resolve().parent.parent
#: What a build reads from the repository (MANIFEST.in adds zoo_configs/ to the sdist).
SOURCES = ("setup.py", "setup.cfg", "pyproject.toml", "README.md", "MANIFEST.in", "zoo_configs", "sb3_pixgoal")
YAML = "zoo_configs/contrastive_td3.yml"


@pytest.fixture(scope="module")
def dist(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The sdist and the wheel built from it, once, from a copy of the sources (no build/ left in the repository)."""
    tmp = tmp_path_factory.mktemp("wheel")
    for name in SOURCES:
        source, target = REPO_ROOT / name, tmp / "src" / name
        if source.is_dir():
            shutil.copytree(source, target, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target)
    command = [sys.executable, "-m", "build", "--no-isolation", "--outdir", str(tmp / "dist"), str(tmp / "src")]
    built = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert built.returncode == 0, built.stdout + built.stderr
    return tmp / "dist"


def test_sdist_and_wheel_carry_the_zoo_yaml(dist: Path) -> None:
    shipped = (REPO_ROOT / YAML).read_bytes()
    (sdist,) = dist.glob("sb3_pixgoal-*.tar.gz")
    with tarfile.open(sdist) as archive:
        top = archive.getnames()[0].split("/")[0]
        assert archive.extractfile(f"{top}/{YAML}").read() == shipped
    (wheel,) = dist.glob("sb3_pixgoal-*.whl")
    with zipfile.ZipFile(wheel) as archive:
        assert [name for name in archive.namelist() if name.endswith(".yml")] == [f"sb3_pixgoal/{YAML}"]
        assert archive.read(f"sb3_pixgoal/{YAML}") == shipped


def test_installed_wheel_finds_its_yaml(dist: Path, tmp_path: Path) -> None:
    (wheel,) = dist.glob("sb3_pixgoal-*.whl")
    site = tmp_path / "site-packages"
    with zipfile.ZipFile(wheel) as archive:
        archive.extractall(site)  # what pip installs: the wheel unpacked
    env = {key: value for key, value in os.environ.items() if key != "SB3_PIXGOAL_ZOO_CONFIG"}
    env["PYTHONPATH"] = str(site)
    code = "from sb3_pixgoal.zoo.config import find_zoo_config, read_zoo_entry; print(find_zoo_config()); "
    code += "print(read_zoo_entry('PixelGoalReacher-v0')['train_freq'])"
    found = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert found.returncode == 0, found.stderr
    assert found.stdout.split() == [str(site / "sb3_pixgoal" / YAML), "2"]
