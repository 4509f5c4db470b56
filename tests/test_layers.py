"""The package's import layers: no module imports one of a layer above its own, and tasks never import
each other. Every import statement counts, function-level ones included (they are read from the source
with `ast`, nothing is imported).

Layers, lowest first, and what each may import besides itself:

    core      vtdexmanip (package), constants, tactile, xp, atomic, safe_load, hashing   nothing
    sim       vtdexmanip.sim.*                                               core
    tasks     vtdexmanip.tasks.*, vtdexmanip.envs                            sim, core
    models    vtdexmanip.models.*   (pure torch, no simulator)               core
    data      vtdexmanip.data.*     (synth drives the tasks)                 tasks, sim, core
    rl        vtdexmanip.rl.*                                                models, tasks, sim, core
    pretrain  vtdexmanip.pretrain.*                                          data, models, core
    app       cli, view, calibrate, planner, curves, bench, sim2real                everything

sim2real/ (distillation, export, deployment) builds runs through rl/; its domain randomization lives in
tasks/ (`tasks.randomization`), its image augmentation in models/ (`models.augment`, pure torch).

Inside models/ the modules are layered too, lowest first: augment (image augmentation), methods (the catalogue), checkpoints (weight
store and readers), mae_blocks, mae, mae_io (vt_mae re-exports the three), vision_backbones, vision (its
Voltron reuses the MAE blocks), encoders (the feature pipeline and `method_table`, which needs to know
which weights are present).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import vtdexmanip

PACKAGE = "vtdexmanip"
ROOT = Path(vtdexmanip.__file__).resolve().parent

ALLOWED = {
    "core": set(),
    "sim": {"core"},
    "tasks": {"sim", "core"},
    "models": {"core"},
    "data": {"tasks", "sim", "core"},
    "rl": {"models", "tasks", "sim", "core"},
    "pretrain": {"data", "models", "core"},
    "app": {"rl", "pretrain", "data", "models", "tasks", "sim", "core"},
}
TOP_LEVEL = {
    "": "core", "constants": "core", "tactile": "core", "xp": "core", "atomic": "core", "safe_load": "core",
    "hashing": "core",
    "envs": "tasks", "cli": "app", "view": "app", "calibrate": "app", "planner": "app", "curves": "app",
    "bench": "app", "sim2real": "app",
}
SUBPACKAGES = {"sim", "tasks", "models", "data", "rl", "pretrain"}
# Inside models/, lowest first (the module docstring).
MODEL_ORDER = ["vtdexmanip.models", "vtdexmanip.models.augment", "vtdexmanip.models.methods",
               "vtdexmanip.models.checkpoints", "vtdexmanip.models.mae_blocks", "vtdexmanip.models.mae",
               "vtdexmanip.models.mae_io", "vtdexmanip.models.vt_mae", "vtdexmanip.models.vision_backbones",
               "vtdexmanip.models.vision", "vtdexmanip.models.encoders"]
# Inside tasks/, a task module may only use these (never a sibling task).
TASK_SHARED = {"vtdexmanip.tasks", "vtdexmanip.tasks.contract", "vtdexmanip.tasks.arrays", "vtdexmanip.tasks.base",
               "vtdexmanip.tasks.rotation", "vtdexmanip.tasks.common", "vtdexmanip.tasks.registry"}


def layer_of(module: str) -> str:
    parts = module.split(".")
    assert parts[0] == PACKAGE, module
    if len(parts) == 1:
        return "core"
    if parts[1] in SUBPACKAGES:
        return parts[1]
    if parts[1] in TOP_LEVEL:
        return TOP_LEVEL[parts[1]]
    raise AssertionError(f"module {module} has no layer: add it to tests/test_layers.py")


def module_name(path: Path) -> tuple[str, bool]:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = list(rel.parts)
    is_package = parts[-1] == "__init__"
    if is_package:
        parts = parts[:-1]
    return ".".join(parts), is_package


def imported_modules(source: str, module: str, is_package: bool) -> set[str]:
    """Every vtdexmanip module `source` imports, relative imports resolved; `from X import name` counts
    as X.name when that is a module of the package, else X."""
    found = set()
    package = module if is_package else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names if alias.name.split(".")[0] == PACKAGE)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != PACKAGE:
                continue
            found.add(target)
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                if _is_module(sub):
                    found.add(sub)
    return found


def _is_module(name: str) -> bool:
    rel = Path(*name.split(".")[1:])
    return (ROOT / rel).with_suffix(".py").is_file() or (ROOT / rel / "__init__.py").is_file()


def all_modules():
    for path in sorted(ROOT.rglob("*.py")):
        name, is_package = module_name(path)
        yield name, is_package, path.read_text()


def layer_violations(modules) -> list[str]:
    bad = []
    for name, is_package, source in modules:
        mine = layer_of(name)
        for dep in sorted(imported_modules(source, name, is_package)):
            theirs = layer_of(dep)
            if theirs != mine and theirs not in ALLOWED[mine]:
                bad.append(f"{name} ({mine}) imports {dep} ({theirs})")
            if mine == "tasks" and name.startswith("vtdexmanip.tasks.") and dep.startswith("vtdexmanip.tasks") \
                    and dep not in TASK_SHARED and dep != name:
                bad.append(f"{name} imports the sibling task {dep}")
            if mine == "models" and theirs == "models" and dep != "vtdexmanip.models":
                assert name in MODEL_ORDER and dep in MODEL_ORDER, f"{name} / {dep}: add to MODEL_ORDER"
                if MODEL_ORDER.index(dep) > MODEL_ORDER.index(name):
                    bad.append(f"{name} imports {dep}, which stands above it in models/")
    return bad


def test_the_allowed_graph_points_down_only():
    # a linear extension exists: no layer may (transitively) reach back to itself
    def reach(layer, seen=()):
        for dep in ALLOWED[layer]:
            assert dep not in seen and dep != layer, f"layer cycle through {layer}"
            reach(dep, seen + (layer,))

    for layer in ALLOWED:
        reach(layer)


def test_every_module_has_a_layer_and_imports_none_above_it():
    modules = list(all_modules())
    assert len(modules) > 40
    assert layer_violations(modules) == []


@pytest.mark.parametrize("module, source, culprit", [
    ("vtdexmanip.sim.render", "def f():\n    from ..rl.train import Trainer\n", "vtdexmanip.rl.train"),
    ("vtdexmanip.models.vt_mae", "from ..tasks import base\n",
     "vtdexmanip.tasks.base"),
    ("vtdexmanip.models.methods", "def f():\n    from .encoders import weights_status\n",
     "vtdexmanip.models.encoders"),
    ("vtdexmanip.tactile", "import vtdexmanip.sim.hand\n", "vtdexmanip.sim.hand"),
    ("vtdexmanip.tasks.handover", "from .table_reorient import rotation_distance\n",
     "vtdexmanip.tasks.table_reorient"),
    ("vtdexmanip.tasks.bottle_cap", "def f():\n    from . import faucet\n", "vtdexmanip.tasks.faucet"),
    ("vtdexmanip.tasks.lever", "from .faucet import mount_homes\n", "vtdexmanip.tasks.faucet"),
    ("vtdexmanip.tasks.inhand_reorient", "from .table_reorient import yaw_quat\n", "vtdexmanip.tasks.table_reorient"),
])
def test_a_bad_import_is_caught(module, source, culprit):
    is_package = False
    bad = layer_violations([(module, is_package, source)])
    assert any(culprit in line for line in bad), bad


def test_an_allowed_import_passes():
    assert layer_violations([("vtdexmanip.rl.train", False, "from ..models.methods import get_method\n"
                              "from ..tasks.base import VTDexEnv\nfrom ..sim import scene\n")]) == []
