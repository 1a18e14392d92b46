"""pyproject.toml: every package folder is installed, and every console command runs a main() of scripts/ (the
folder installs as seagrasp_scripts), so `seagrasp-NAME` and `python scripts/NAME.py` are the same tool."""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONFIG = tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_every_package_folder_is_installed():
    listed = set(CONFIG["tool"]["setuptools"]["packages"])
    found = {
        ".".join(p.parent.relative_to(ROOT).parts)
        for top in ("approach", "calib", "detect", "robots")
        for p in (ROOT / top).rglob("__init__.py")
    }
    assert found <= listed, f"add to [tool.setuptools].packages in pyproject.toml: {sorted(found - listed)}"
    assert CONFIG["tool"]["setuptools"]["package-dir"] == {"seagrasp_scripts": "scripts"}


def test_every_command_is_a_script_main():
    commands = CONFIG["project"]["scripts"]
    for tool in ("calibrate_camera", "calibrate_handeye", "register_stereo", "approach_grasp", "replay_trials",
                 "export_ros", "import_ros"):  # fmt: skip
        assert f"seagrasp-{tool.replace('_', '-')}" in commands
    for name, target in commands.items():
        module, func = target.split(":")
        pkg, mod = module.split(".")
        assert pkg == "seagrasp_scripts" and name == f"seagrasp-{mod.replace('_', '-')}" and func == "main"
        tree = ast.parse((ROOT / "scripts" / f"{mod}.py").read_text())
        assert any(isinstance(n, ast.FunctionDef) and n.name == "main" for n in tree.body), target
