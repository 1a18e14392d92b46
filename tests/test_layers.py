"""The layers point one way: robots <- calib, detect <- approach <- harness (README, "Layout").

Every first-party import statement of every module is read from the source (nothing is imported), and an
edge that points the wrong way fails with the module, the line and the rule it breaks.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("robots", "calib", "detect", "approach")

# The harness: the simulator and everything that scores against its truth. It may import the library;
# the library never imports it.
HARNESS = (
    "robots.sim",
    "calib.sim_cell",
    "calib.synthetic",
    "calib.real_sets",
    "detect.evaluation",
    "approach.trials",
    "approach.demo",
    "approach.report",
)

# What each library package may import (besides itself and third-party code).
ALLOWED = {
    "robots": {"robots"},
    "calib": {"robots", "calib"},
    "detect": {"robots", "detect"},
    "approach": {"robots", "calib", "detect", "approach"},
}


# Function-level first-party imports the library keeps on purpose, each with its reason.
LAZY_ALLOWED = {
    # The ur_rtde child process imports robots.ur to start; scipy and Pinocchio would add ~0.4 s to every
    # start and rearm, and the child needs neither.
    "robots.ur._driver": {"robots.frames", "robots.kinematics"},
    "robots.ur._controller": {"robots.frames"},
}


@dataclass(frozen=True)
class Edge:
    module: str
    target: str
    line: int
    lazy: bool


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _in(module: str, prefixes: tuple[str, ...]) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


def _type_checking_imports(tree: ast.Module) -> set[int]:
    """ids of the import nodes under ``if TYPE_CHECKING:`` (annotations only: edges, but not lazy imports)."""
    out: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
            out.update(id(n) for n in ast.walk(node) if isinstance(n, ast.Import | ast.ImportFrom))
    return out


def _edges() -> list[Edge]:
    out = []
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            mod = _module_name(path)
            tree = ast.parse(path.read_text(encoding="utf-8"))
            typing_only = _type_checking_imports(tree)
            for node in ast.walk(tree):
                if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    targets = [node.module]
                elif isinstance(node, ast.Import):
                    targets = [a.name for a in node.names]
                else:
                    continue
                for t in targets:
                    if t.split(".")[0] in PACKAGES:
                        out.append(Edge(mod, t, node.lineno, node.col_offset > 0 and id(node) not in typing_only))
    return out


EDGES = _edges()


def test_the_walk_sees_the_tree() -> None:
    """Guard against a walk that finds nothing (and so passes whatever the imports are)."""
    modules = {e.module for e in EDGES}
    assert {"detect.pipeline", "approach.grasp", "calib.handeye", "robots.kinematics"} <= modules
    assert len(EDGES) > 50


def test_the_library_never_imports_the_harness() -> None:
    bad = [e for e in EDGES if not _in(e.module, HARNESS) and _in(e.target, HARNESS)]
    assert not bad, "library modules importing the harness:\n" + "\n".join(
        f"  {e.module}:{e.line} imports {e.target}" for e in bad
    )


def test_library_packages_import_only_lower_layers() -> None:
    bad = []
    for e in EDGES:
        if _in(e.module, HARNESS):
            continue
        pkg, target_pkg = e.module.split(".")[0], e.target.split(".")[0]
        if target_pkg not in ALLOWED[pkg]:
            bad.append(f"  {e.module}:{e.line} imports {e.target} ({pkg} may import {sorted(ALLOWED[pkg])})")
    assert not bad, "imports against the layers:\n" + "\n".join(bad)


def test_no_function_level_imports_in_the_library() -> None:
    """Lazy first-party imports are how cycles hide; with one-way layers none is needed."""
    bad = [
        e
        for e in EDGES
        if e.lazy and not _in(e.module, HARNESS) and e.target not in LAZY_ALLOWED.get(e.module, set())
    ]
    assert not bad, "function-level first-party imports:\n" + "\n".join(
        f"  {e.module}:{e.line} imports {e.target}" for e in bad
    )


@pytest.mark.parametrize(
    "script", ["approach_grasp.py", "calibrate_handeye.py", "register_stereo.py", "calibrate_eye_to_hand.py"]
)
def test_real_robot_paths_import_no_simulator(script: str) -> None:
    """A script run with ``--robot ur`` against an address where nothing listens fails to connect, and by then
    it must not have imported the simulated cell (the real path does not depend on the harness)."""
    code = (
        "import runpy, sys\n"
        f"sys.argv = [{script!r}, '--robot', 'ur', '--robot-ip', '127.0.0.254']\n"
        "try:\n"
        f"    runpy.run_path({str(ROOT / 'scripts' / script)!r}, run_name='__main__')\n"
        "except BaseException:\n"
        "    pass\n"
        "print('SIM:' + ','.join(sorted(m for m in sys.modules if m.startswith('robots.sim'))))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    line = [ln for ln in out.stdout.splitlines() if ln.startswith("SIM:")]
    assert line, f"the script did not run: {out.stderr[-2000:]}"
    assert line[-1] == "SIM:", f"{script} --robot ur imported the simulator: {line[-1][4:]}"
