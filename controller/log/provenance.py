"""Provenance: what a run was made with (ciddp's and its libraries' versions, the source tree's
commit, the files the run read, the planner's build), the log's meta/versions."""

from __future__ import annotations

import functools
import importlib.metadata
import platform
import subprocess
from pathlib import Path


def software_versions(git: GitDescribe | None = None) -> dict:
    """The versions of ciddp and what it runs on, and the source tree's commit (git).

    `git`: a GitDescribe started earlier (it takes some milliseconds); default: run one now."""
    versions = dict(_package_versions())
    versions["python"] = platform.python_version()
    versions["git"] = (git or GitDescribe()).result()
    return versions


def run_versions(files: dict | None, planner_build: str | None, git: GitDescribe | None = None) -> dict:
    """meta/versions of a run: software_versions(git), the files the run reads besides the scenario
    (`files`: {role: (path, digest)}, as controller.scenario.read_files gives them, e.g. "robot_file"
    and "mjcf", each recorded as "<path> sha256:..."; none when None) and the planner's build."""
    inputs = {role: f"{path} {digest}" for role, (path, digest) in (files or {}).items()}
    return {**software_versions(git), **inputs, "planner_build": planner_build}


@functools.cache
def _package_versions() -> tuple[tuple[str, str | None], ...]:
    found = []
    for package in ("ciddp", "mujoco", "casadi", "rerun-sdk", "numpy"):
        try:
            found.append((package, importlib.metadata.version(package)))
        except importlib.metadata.PackageNotFoundError:
            found.append((package, None))
    return tuple(found)


SOURCE_TREE = Path(__file__).resolve().parents[2]  # the folder holding the controller package (controller/log/..)


class GitDescribe:
    """`git describe --dirty` of ciddp's source tree (the commit, + "-dirty"), run in the background.

    Started when a RunLogger is made, so that it runs while the experiment
    is built; result() waits for it. None when `tree` (default: the folder
    holding the controller package) is not the top of a git checkout: an installed
    ciddp inside a user's own git project must not record that project's
    commit as ciddp's."""

    def __init__(self, tree: Path = SOURCE_TREE):
        self._process = None
        self._result: str | None = None
        if not (tree / ".git").exists():  # a folder in a checkout, or a file in a git worktree
            return
        try:
            self._process = subprocess.Popen(
                ["git", "describe", "--always", "--dirty", "--abbrev=40"],
                cwd=tree, stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        except OSError:
            pass

    def result(self) -> str | None:
        if self._process is not None:
            try:
                out, _ = self._process.communicate(timeout=5)
                self._result = (out.strip() or None) if self._process.returncode == 0 else None
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.communicate()
            self._process = None
        return self._result
