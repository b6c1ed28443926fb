"""Layering: perception imports nothing from sim or harvest, and importing any of its modules leaves MuJoCo
unloaded, so the same perception runs on a real camera (issue 12)."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

PERCEPTION = Path(__file__).resolve().parent.parent / "perception"
MODULES = sorted(".".join(p.relative_to(PERCEPTION.parent).with_suffix("").parts)
                 for p in PERCEPTION.rglob("*.py") if p.name != "__init__.py")


def _imported_roots(path: Path) -> set[str]:
    roots = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            roots |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            roots.add(node.module.split(".")[0])
    return roots


def test_perception_imports_neither_sim_nor_harvest():
    offenders = {str(p.relative_to(PERCEPTION.parent)): sorted(_imported_roots(p) & {"sim", "harvest", "mujoco"})
                 for p in PERCEPTION.rglob("*.py")}
    assert {k: v for k, v in offenders.items() if v} == {}


def test_importing_every_perception_module_leaves_mujoco_out():
    code = ("import importlib, sys\n"
            f"for m in {MODULES!r}:\n"
            "    importlib.import_module(m)\n"
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('mujoco', 'sim', 'harvest'))\n"
            "print(len(sys.modules), bad)\n"
            "sys.exit(1 if bad else 0)\n")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert run.returncode == 0, run.stdout + run.stderr
    assert len(MODULES) > 30


def test_sim_imports_nothing_from_harvest():
    """Data flows one way: the simulator produces perception's vocabulary and never reaches up into harvest."""
    sim_dir = PERCEPTION.parent / "sim"
    offenders = {str(p.relative_to(sim_dir.parent)): sorted(_imported_roots(p) & {"harvest"})
                 for p in sim_dir.rglob("*.py")}
    assert {k: v for k, v in offenders.items() if v} == {}
