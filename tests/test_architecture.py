"""The dependency rules of docs/design.md ("The house"), read from the imports of every module.

Each module of planner/ and controller/ is parsed (never imported) and every import in it is
collected, wherever it stands (a function's own imports too), with the names an
``importlib.import_module`` call is given as a literal (or the literal head of an f-string).
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
MODULES = sorted([*REPO.glob("planner/**/*.py"), *REPO.glob("controller/**/*.py")])

# What planner/ may import besides the standard library and itself: pure maths.
PLANNER_THIRD_PARTY = {"numpy", "casadi"}
# The modules that may import mujoco, each with its reason (design.md states the same list).
MUJOCO_IMPORTERS = {
    "controller/plant/": "the plant: loads the MJCF and steps it",
    "controller/check_robot.py": "the robot file against its compiled MJCF (kinematics, Jacobians; no step)",
    "controller/render.py": "draws a log's states with MuJoCo's renderer (no step)",
    "controller/baselines.py": "the finite-difference baseline (mjd_transitionFD)",
    "controller/mjcf_tree.py": "reads the compiled MJCF into plain data (planner.tree builds the model from it)",
    "controller/tree_bench.py": "planner.tree against MuJoCo and adam-robotics (no step)",
}
# MuJoCo's step, named (called, or looked up) only by the plant's modules.
MUJOCO_STEPS = {"mj_step", "mj_step1", "mj_step2"}
RERUN_IMPORTERS = {"controller/log/": "rerun logging; reading .rrd files back"}
RAY_IMPORTERS = {"controller/sweep/ray.py": "the sweep's Ray backend"}
# The log takes plain data (the scenario's dict, the files the run read): it never imports the scenario.
LOG_FORBIDDEN = {"controller.scenario"}
# The command lines: controller/cli.py is imported by no module; controller/sweep/cli.py only by it.
CLI_IMPORTERS = {"controller.cli": set(), "controller.sweep.cli": {"controller/cli.py"}}


def relative(path: Path) -> str:
    return path.relative_to(REPO).as_posix()


def module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path) -> set[str]:
    """Every module name the file imports (for `from a.b import c`: a.b and a.b.c, since c may be
    a module), relative imports resolved, the project's own without their ciddp. prefix (as
    module_name names them: planner..., controller...)."""
    return {name.removeprefix("ciddp.") for name in _imports(path)}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    package = module_name(path) if path.name == "__init__.py" else module_name(path).rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names)
        elif isinstance(node, ast.Call) and _called(node) in ("import_module", "__import__") and node.args:
            name = _literal_head(node.args[0])
            if name:
                found.add(name)
    return found


def _called(call: ast.Call) -> str | None:
    f = call.func
    return f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else None


def _literal_head(node) -> str | None:
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return node.value
    if isinstance(node, ast.JoinedStr) and node.values and isinstance(node.values[0], ast.Constant):
        return node.values[0].value.rstrip(".") or None
    return None


def top_levels(names: set[str]) -> set[str]:
    return {name.split(".")[0] for name in names}


def allowed(path: Path, importers: dict) -> bool:
    where = relative(path)
    return any(where == rule or (rule.endswith("/") and where.startswith(rule)) for rule in importers)


def test_every_module_is_read():
    names = {relative(p) for p in MODULES}
    assert {"planner/ddp.py", "controller/plant/mujoco.py", "controller/sweep/run.py",
            "controller/log/writer.py"} <= names


@pytest.mark.parametrize("path", [p for p in MODULES if relative(p).startswith("planner/")], ids=relative)
def test_the_planner_is_pure_maths(path):
    """planner never imports controller (dependencies point one way), mujoco, rerun or ray: its only
    third-party imports are numpy and casadi."""
    outside = top_levels(imports(path)) - set(sys.stdlib_module_names) - {"planner", "__future__"}
    assert not outside - PLANNER_THIRD_PARTY, f"{relative(path)} imports {sorted(outside - PLANNER_THIRD_PARTY)}"


@pytest.mark.parametrize("library, importers", [("mujoco", MUJOCO_IMPORTERS), ("rerun", RERUN_IMPORTERS),
                                                ("ray", RAY_IMPORTERS)])
def test_only_their_modules_import_mujoco_rerun_and_ray(library, importers):
    found = sorted(relative(p) for p in MODULES if library in top_levels(imports(p)) and not allowed(p, importers))
    assert not found, f"{library} is imported by {found}; only by {sorted(importers)}"


def test_only_the_plant_steps_mujoco():
    found = []
    for path in MODULES:
        if allowed(path, {"controller/plant/": ""}):
            continue
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            name = node.attr if isinstance(node, ast.Attribute) else node.id if isinstance(node, ast.Name) else None
            if name in MUJOCO_STEPS:
                found.append(f"{relative(path)}:{node.lineno} {name}")
    assert not found, f"MuJoCo is stepped outside controller/plant/: {found}"


def test_the_generic_converter_knows_no_robot_and_no_scenario():
    path = REPO / "controller/typed_toml.py"
    ours = {name for name in imports(path) if name.split(".")[0] in ("controller", "planner")}
    assert ours <= {"planner.settings", "planner.settings.problem"}, f"controller/typed_toml.py imports {sorted(ours)}"


def test_the_log_takes_plain_data_and_never_imports_the_scenario():
    """controller/log/ is given the scenario as its dict (scenario_to_dict) and the files the run read
    (read_files) by its callers: none of its modules imports controller.scenario."""
    found = sorted(f"{relative(p)} imports {name}" for p in MODULES if allowed(p, {"controller/log/": ""})
                   for name in imports(p) if any(name == f or name.startswith(f + ".") for f in LOG_FORBIDDEN))
    assert not found, f"{found}: the log takes plain data; its callers pass scenario_to_dict(scenario)"


def test_the_command_lines_are_imported_only_by_the_command_line():
    for cli, importers in CLI_IMPORTERS.items():
        found = sorted(relative(p) for p in MODULES if cli in imports(p) and relative(p) not in importers)
        assert not found, f"{cli} is imported by {found}"


def test_the_sweep_modules_import_each_other_not_the_package_face():
    """controller/sweep/__init__.py re-exports for the rest of the project; inside the package each module
    imports the module that does the job (so the face can import them all without a cycle)."""
    submodules = {p.stem for p in REPO.glob("controller/sweep/*.py")} - {"__init__"}
    found = []
    for path in REPO.glob("controller/sweep/*.py"):
        if path.name == "__init__.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module == "ciddp.controller.sweep":
                found += [f"{relative(path)}:{node.lineno} {a.name}" for a in node.names if a.name not in submodules]
            elif isinstance(node, ast.Import):
                found += [f"{relative(path)}:{node.lineno}" for a in node.names if a.name == "ciddp.controller.sweep"]
    assert not found, f"{found}: import the module that does the job (controller.sweep.table, ...), not the face"
