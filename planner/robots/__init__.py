"""The robot registry: every module in this folder that defines ``ROBOT`` is a robot.

Robots register themselves by being here (like file formats in meshio): the
CLI's choices, ``ciddp robots`` and the scenario loader all read
:func:`names`. A robot outside the package is a path to its Python file
(:func:`load`); nothing in the package needs editing for it.
"""

from __future__ import annotations

import importlib
import importlib.util
import pkgutil
import sys
from pathlib import Path

from planner.robot import Robot

PACKAGE_DIR = Path(__file__).resolve().parent  # the registered robots' folder
_loaded: dict[str, Robot] = {}


class RobotError(ValueError):
    """A robot that cannot be found or loaded: the message is one line for the user."""


def names() -> tuple[str, ...]:
    """The registered robots: the modules of this package, by name."""
    return tuple(sorted(m.name for m in pkgutil.iter_modules([str(PACKAGE_DIR)]) if not m.name.startswith("_")))


def looks_like_path(name_or_path: str) -> bool:
    return name_or_path.endswith(".py") or "/" in name_or_path


def load(name_or_path: str, relative_to: Path | None = None) -> Robot:
    """A registered robot by name, or the robot of a Python file (relative to `relative_to`)."""
    if looks_like_path(name_or_path):
        path = Path(name_or_path)
        if not path.is_absolute() and relative_to is not None:
            path = relative_to / path
        return _load_file(path.resolve())
    if name_or_path not in names():
        raise RobotError(f"unknown robot {name_or_path!r} (known: {', '.join(names())}; "
                         f"or give the path of a robot file)")
    return _load_file(PACKAGE_DIR / f"{name_or_path}.py")


def _load_file(path: Path) -> Robot:
    key = str(path)
    if key in _loaded:
        return _loaded[key]
    if not path.is_file():
        raise RobotError(f"{path}: robot file not found")
    if path.parent == PACKAGE_DIR:
        module = importlib.import_module(f"planner.robots.{path.stem}")
    else:
        module = _import_file(path)
    robot = getattr(module, "ROBOT", None)
    if not isinstance(robot, Robot):
        raise RobotError(f"{path}: a robot file must define ROBOT = planner.robot.Robot(...)")
    robot = robot.located(path)
    _loaded[key] = robot
    return robot


def _import_file(path: Path):
    name = f"ciddp_user_robot_{abs(hash(str(path)))}"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except (Exception, SystemExit) as exc:  # a user's file: any error (or exit) in it is theirs to fix, in one line
        del sys.modules[name]
        where = ""
        tb = exc.__traceback__
        while tb is not None:
            if tb.tb_frame.f_code.co_filename == str(path):
                where = f" (line {tb.tb_lineno})"
            tb = tb.tb_next
        message = " ".join(str(exc).split())
        raise RobotError(f"{path}{where}: cannot load robot file: {type(exc).__name__}: {message}") from None
    return module
