"""The files a command writes: claimed before any work, never overwritten, strict JSON.

Every output (a log, a summary) is *claimed* before the run: created empty with
O_EXCL, so a name that exists, a directory that cannot be written or a parent
that is a file is one line for the user before anything is computed, and two
runs started at the same moment never get the same file. Nothing here imports
rerun, so the command line stays quick.
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path
from typing import Any


class OutputError(Exception):
    """An output file that cannot be created: one line for the user."""


def claim(path: str | os.PathLike, what: str) -> Path:
    """Create `path` empty and exclusively (making missing parent directories); return it.

    `what` names the file in messages (e.g. "--out"). Raises OutputError if it
    exists or cannot be created."""
    path = Path(path)
    _make_parent(path, what)
    try:
        _create_exclusive(path)
    except FileExistsError:
        kind = "is a directory" if path.is_dir() else "already exists"
        raise OutputError(f"{what} {path}: {kind}; choose another name (nothing is overwritten)") from None
    except OSError as e:
        raise OutputError(f"{what} {path}: cannot create: {_reason(e, path)}") from None
    return path


def claim_next_free(directory: str | os.PathLike, stem: str, suffix: str, what: str,
                    attempts: int = 10_000) -> Path:
    """directory/<stem><suffix>, else <stem>-1<suffix>, -2, ...: the first free name, claimed atomically.

    Two runs started in the same second both get a file (O_EXCL decides who gets which)."""
    directory = Path(directory)
    first = directory / f"{stem}{suffix}"
    _make_parent(first, what)
    for k in range(attempts):
        path = first if k == 0 else directory / f"{stem}-{k}{suffix}"
        try:
            _create_exclusive(path)
            return path
        except FileExistsError:
            continue
        except OSError as e:
            raise OutputError(f"{what} {path}: cannot create: {_reason(e, path)}") from None
    raise OutputError(f"{what} {first}: {attempts} names like it are taken in {directory}")


def claim_directory(path: str | os.PathLike, what: str) -> Path:
    """Make `path` a directory (with its missing parents) to claim new files in; return it.

    An existing directory is fine: the files claimed in it are what must be new."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise OutputError(f"{what} {path}: exists and is not a directory") from None
    except OSError as e:
        raise OutputError(f"{what} {path}: cannot create: {_reason(e, path)}") from None
    return path


def check_distinct(outputs: list[tuple[str, str | os.PathLike]]) -> None:
    """Refuse two outputs, (what, path) each, that name the same path once links, "." and ".." are resolved.

    Checked before any claim: otherwise the second claim would find the first
    one's empty file and call it "already exists"."""
    seen: dict[str, tuple[str, str | os.PathLike]] = {}
    for what, path in outputs:
        key = os.path.realpath(path)
        if key in seen:
            first_what, first_path = seen[key]
            raise OutputError(f"{first_what} {first_path} and {what} {path}: the same path; "
                              f"give each output its own name")
        seen[key] = (what, path)


# The directories a claim made for its file, deepest first: release() removes them again if empty.
_MADE_FOR: dict[Path, list[Path]] = {}


def _make_parent(path: Path, what: str) -> None:
    missing = [d for d in path.parents if not d.exists()]
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputError(f"{what} {path}: cannot create its directory: {_reason(e, path)}") from None
    if missing:
        _MADE_FOR[path] = missing


def _create_exclusive(path: Path) -> None:
    os.close(os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644))


def release(path: Path | None) -> None:
    """Remove a claimed file that is still empty (the run never wrote it), and the directories its
    claim made for it if they are empty now."""
    try:
        if path is not None and path.is_file() and path.stat().st_size == 0:
            path.unlink()
            for directory in _MADE_FOR.pop(path, []):
                directory.rmdir()   # deepest first; one that is not empty stops it (OSError)
    except OSError:
        pass


def _reason(e: OSError, path: Path) -> str:
    above = _file_above(path)
    if above is not None:
        return f"{above} is a file, not a directory"
    return e.strerror or str(e)


def _file_above(path: Path) -> Path | None:
    """The first parent of `path` that is a regular file, if any."""
    for parent in path.parents:
        if parent.is_file():
            return parent
    return None


# ----------------------------------------------------------------------------- names
_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]+")


def safe_stem(name: str, default: str = "run") -> str:
    """`name` as one file name: path separators and odd characters become "_", no leading dots.

    A scenario's `name` is free text; as a log's file name it must stay inside
    the log directory ("../.." cannot climb out) and never be empty."""
    stem = _UNSAFE.sub("_", name).strip("._-")
    return stem or default


# ----------------------------------------------------------------------------- JSON
def finite_or_none(value: Any) -> Any:
    """`value` with every non-finite float (NaN, +-inf) replaced by None (JSON null)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_or_none(v) for v in value]
    return value


def strict_json(value: Any) -> str:
    """Strict JSON text (RFC 8259: no NaN or Infinity; those become null), indented, ending in a newline."""
    return json.dumps(finite_or_none(value), indent=2, allow_nan=False) + "\n"


def write_json(path: Path, value: Any, what: str = "--json", *, claimed: bool = False) -> None:
    """Write strict JSON to `path`: a new file, or (claimed=True) the empty file this command claimed."""
    try:
        with open(path, "w" if claimed else "x") as f:
            f.write(strict_json(value))
    except FileExistsError:
        raise OutputError(f"{what} {path}: already exists; choose another name (nothing is overwritten)") from None
    except OSError as e:
        raise OutputError(f"{what} {path}: cannot write: {_reason(e, path)}") from None
