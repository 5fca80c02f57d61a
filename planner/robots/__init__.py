"""The robot registry: every module in this folder that defines ``ROBOT`` is a robot.

Robots register themselves by being here (like file formats in meshio): the
CLI's choices, ``ciddp robots`` and the scenario loader all read
:func:`names`. A robot outside the package is a path to its Python file
(:func:`load`); nothing in the package needs editing for it.
"""

from __future__ import annotations

import hashlib
import importlib.util
import pkgutil
import sys
from pathlib import Path

from ciddp.planner.mjcf_robot import RobotFromMJCF
from ciddp.planner.robot import Robot

PACKAGE_DIR = Path(__file__).resolve().parent  # the registered robots' folder
_loaded: dict[str, tuple[str, Robot]] = {}   # path -> (sha256 of the file's content, its robot)
_executed: dict[str, str] = {}               # module name -> sha256 of the content it was executed from


class RobotError(ValueError):
    """A robot that cannot be found or loaded: the message is one line for the user."""


def names() -> tuple[str, ...]:
    """The registered robots: the modules of this package, by name."""
    return tuple(sorted(m.name for m in pkgutil.iter_modules([str(PACKAGE_DIR)]) if not m.name.startswith("_")))


def is_robot_path(name_or_path: str) -> bool:
    """A robot file's path (it ends in .py or has a directory in it) rather than a registered robot's name."""
    return name_or_path.endswith(".py") or "/" in name_or_path


def load(name_or_path: str, relative_to: Path | None = None) -> Robot:
    """A registered robot by name, or the robot of a Python file (relative to `relative_to`)."""
    if is_robot_path(name_or_path):
        path = Path(name_or_path)
        if path.suffix != ".py":  # importlib finds no loader for any other file: say what was meant
            raise RobotError(f"{name_or_path}: not a robot file (expected a robot .py file defining ROBOT, or a "
                             f"registered robot name: {', '.join(names())})")
        if not path.is_absolute() and relative_to is not None:
            path = relative_to / path
        return _load_file(path.resolve())
    if name_or_path not in names():
        raise RobotError(f"unknown robot {name_or_path!r} (known: {', '.join(names())}; "
                         f"or give the path of a robot file)")
    return _load_file(PACKAGE_DIR / f"{name_or_path}.py")


def _load_file(path: Path) -> Robot:
    """The robot of a file, loaded once per content: a file edited while the process runs loads again."""
    if not path.is_file():
        raise RobotError(f"{path}: robot file not found")
    source = path.read_bytes()
    digest = hashlib.sha256(source).hexdigest()
    cached = _loaded.get(str(path))
    if cached is not None and cached[0] == digest:
        return cached[1]
    robot = getattr(_import_file(path, source, digest), "ROBOT", None)
    if not isinstance(robot, (Robot, RobotFromMJCF)):
        raise RobotError(f"{path}: a robot file must define ROBOT = planner.robot.Robot(...) "
                         f"or planner.mjcf_robot.RobotFromMJCF(...)")
    try:
        robot = robot.located(path)  # a RobotFromMJCF reads its MJCF here
    except ValueError as exc:  # MJCFRobotError, or a Robot's own data check: one line
        raise RobotError(" ".join(str(exc).split())) from None
    _loaded[str(path)] = (digest, robot)
    return robot


def _import_file(path: Path, source: bytes, digest: str):
    """The module of a robot file; any error (or exit) in it is the file's to fix: one RobotError line.

    A registered file is the module ``ciddp.planner.robots.NAME``, the one that ``import`` gives, so that it
    runs once per content however it is reached (a user's file may build on it); a user's file gets a
    name of its own. `digest` is the content's: a module executed from other content runs again. It runs
    from `source`, the bytes hashed, not through the bytecode cache (whose check is the file's mtime in
    seconds and its size: an edit within a second of the same length would run the old code) and without
    writing a __pycache__ into the user's folder."""
    registered = path.parent == PACKAGE_DIR
    name = f"{__name__}.{path.stem}" if registered else f"ciddp_user_robot_{abs(hash(str(path)))}"
    module = sys.modules.get(name)
    if registered and module is not None and Path(getattr(module, "__file__", "")).resolve() == path:
        # A module imported by `import` has no digest here: it is taken as the file's present content.
        if _executed.setdefault(name, digest) == digest:
            return module
    spec = importlib.util.spec_from_loader(name, loader=None, origin=str(path))
    module = importlib.util.module_from_spec(spec)
    module.__file__ = str(path)
    sys.modules[name] = module
    try:
        exec(compile(source, str(path), "exec", dont_inherit=True), vars(module))  # not our __future__s
    except (Exception, SystemExit) as exc:  # a robot file's error (or exit) is the file's to fix, in one line
        del sys.modules[name]
        _executed.pop(name, None)
        raise RobotError(_load_error(path, exc)) from None
    _executed[name] = digest
    if registered:  # as the import system does, so that `ciddp.planner.robots.NAME` is an attribute too
        setattr(sys.modules[__name__], path.stem, module)
    return module


def _load_error(path: Path, exc: BaseException) -> str:
    """One line: the file, the line in it where the error was raised (the deepest), what went wrong."""
    line, message = None, str(exc)
    if isinstance(exc, SyntaxError) and exc.filename == str(path):  # raised before any line of it ran
        line, message = exc.lineno, exc.msg
    tb = exc.__traceback__
    while tb is not None:
        if tb.tb_frame.f_code.co_filename == str(path):
            line = tb.tb_lineno
        tb = tb.tb_next
    where = f" (line {line})" if line is not None else ""
    return f"{path}{where}: cannot load robot file: {type(exc).__name__}: {' '.join(message.split())}"
