"""Installation as a user gets it: every imported package declared, and a wheel that runs from anywhere.

The wheel test builds the package into a wheel (`pip wheel .`, what `pip install .`
does first), installs it (not editable) into a fresh virtual environment, from
the package index pip is configured with, then runs `ciddp` from an empty
directory: the scenarios and MJCF files must come with the package, and the log
must land under ./runs/out there.
"""

import ast
import importlib.metadata
import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("planner", "controller")   # the folders of the ciddp package


def imported_top_level_modules() -> set[str]:
    names = set()
    for package in PACKAGES:
        for path in (REPO / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.Import):
                    names |= {alias.name.split(".")[0] for alias in node.names}
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names.add(node.module.split(".")[0])
    return names - set(sys.stdlib_module_names) - {"ciddp", "__future__"}


# Modules of optional extras that a test venv may lack (so their distribution cannot be looked up).
NOT_INSTALLED = {"adam": "adam-robotics"}


def declared_distributions() -> set[str]:
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    requirements = list(project["dependencies"])
    for extra in project.get("optional-dependencies", {}).values():
        requirements += extra
    return {_normalise(re.match(r"[A-Za-z0-9_.-]+", r).group()) for r in requirements}


def _normalise(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def test_every_imported_package_is_declared():
    """pyproject.toml names the distribution of every third-party module the code imports."""
    by_module = importlib.metadata.packages_distributions()
    declared = declared_distributions()
    missing = {}
    for module in sorted(imported_top_level_modules()):
        distributions = {_normalise(d) for d in by_module.get(module, [NOT_INSTALLED.get(module, module)])}
        if not distributions & declared:
            missing[module] = sorted(distributions)
    assert not missing, f"imported but not declared in pyproject.toml: {missing}"
    assert {"pyarrow", "pillow", "rerun-sdk", "mujoco", "casadi", "numpy", "matplotlib"} <= declared


def copy_source(to: Path) -> Path:
    """The files a source checkout ships, without outputs or caches."""
    to.mkdir()
    for name in ("pyproject.toml", "README.md", "__init__.py", "__main__.py"):
        shutil.copy2(REPO / name, to / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "out", "*.rrd", "*.egg-info")
    for name in ("planner", "controller", "mjcf", "runs"):
        shutil.copytree(REPO / name, to / name, ignore=ignore)
    return to


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel of a copy of the source, built once for both tests (pip's isolated build)."""
    root = tmp_path_factory.mktemp("wheel")
    source = copy_source(root / "src")
    built = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps",
                            "-w", str(root / "dist"), str(source)], capture_output=True, text=True, timeout=600)
    assert built.returncode == 0, built.stderr[-3000:]
    wheel, = (root / "dist").glob("ciddp-*.whl")
    return wheel


def test_the_wheel_holds_ciddp_alone_with_its_data(wheel):
    """One import name in site-packages (planner, controller and runs are names other projects on
    the package index use), and the scenarios, sweep files, MJCF and the plant's C inside it."""
    import zipfile

    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert top == {"ciddp"}, top
    shipped = [*REPO.glob("mjcf/*.xml"), *REPO.glob("runs/*.toml"), *REPO.glob("runs/sweeps/*.toml"),
               *REPO.glob("planner/robots/*.py"), REPO / "controller" / "plant" / "plant_step.c", REPO / "__main__.py"]
    missing = [p.relative_to(REPO).as_posix() for p in shipped if f"ciddp/{p.relative_to(REPO).as_posix()}" not in names]
    assert len(shipped) > 40 and not missing, missing


@pytest.mark.slow
def test_a_wheel_installed_in_a_fresh_venv_runs_from_an_empty_directory(wheel, tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    python, ciddp = venv / "bin" / "python", venv / "bin" / "ciddp"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    # --no-compile: pip's byte-compiling of every dependency (half the install's CPU) checks
    # nothing here; what the commands import is compiled as they import it.
    install = subprocess.run([str(python), "-m", "pip", "install", "-q", "--no-compile", str(wheel)],
                             capture_output=True, text=True, timeout=1800, env=env)
    assert install.returncode == 0, install.stderr[-3000:]

    empty = tmp_path / "empty"
    empty.mkdir()

    def run(*args):
        return subprocess.run([str(ciddp), *args], capture_output=True, text=True, timeout=600, cwd=empty,
                              env=env)

    where = subprocess.run([str(python), "-c", "import ciddp, ciddp.planner.robots; print(ciddp.__file__)"],
                           capture_output=True, text=True, cwd=empty, env=env)
    assert where.returncode == 0 and Path(where.stdout.strip()).is_relative_to(venv), where.stdout + where.stderr

    # Beside the package index's own `runs` (a workflow library): both import, neither shadows the other.
    beside = subprocess.run([str(python), "-m", "pip", "install", "-q", "runs"], capture_output=True, text=True,
                            timeout=600, env=env)
    assert beside.returncode == 0, beside.stderr[-3000:]
    both = subprocess.run([str(python), "-c", "import runs, ciddp.runs; print(runs.__file__); print(ciddp.runs.__file__)"],
                          capture_output=True, text=True, cwd=empty, env=env)
    theirs, ours = both.stdout.split()
    assert both.returncode == 0 and Path(theirs).parent.name == "runs" and Path(ours).parent.parent.name == "ciddp"

    version = run("--version")
    from ciddp import __version__
    assert version.returncode == 0 and version.stdout.strip() == f"ciddp {__version__}", version.stdout
    listed = run("list")
    assert listed.returncode == 0 and "hop_in_place" in listed.stdout, listed.stderr

    ran = run("run", "hop_in_place", "--duration", "0.2")
    assert ran.returncode == 0, ran.stderr[-3000:]
    logs = list((empty / "runs" / "out").glob("hop_in_place-*.rrd"))
    assert len(logs) == 1, sorted(p.name for p in empty.rglob("*"))
    assert f"log: {Path('runs') / 'out' / logs[0].name}" in ran.stderr

    replayed = run("replay", str(logs[0].relative_to(empty)), "--verify")
    assert replayed.returncode == 0 and "verified: 200 plant steps" in replayed.stdout, replayed.stdout + \
        replayed.stderr
