"""Headless video of a logged run: MuJoCo's offscreen renderer on the robot's MJCF.

The OpenGL backend: the user's MUJOCO_GL if set, else EGL if it works here,
else OSMesa. Each is probed in a subprocess, since a backend that fails to
initialise can leave the process unable to try the other. mujoco reads
MUJOCO_GL once, at import; if it was imported before the choice, its renderer
is pointed at the chosen context class (see _adopt_backend).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from ciddp.controller.trace import Trace
from ciddp.controller.world import FORCE_ARROW_M_PER_N, contact_points, force_vectors

HEADLESS_BACKENDS = ("egl", "osmesa")


def _probe_scene() -> None:
    """Render one 16x16 frame of a sphere offscreen; raises if the GL backend does not work."""
    import mujoco
    model = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom type="sphere" size=".1"/></worldbody></mujoco>')
    renderer = mujoco.Renderer(model, 16, 16)
    renderer.update_scene(mujoco.MjData(model))
    renderer.render()
    renderer.close()


# _probe_scene in a fresh interpreter, from the same copy of this package.
_PROBE = (f"import sys; sys.path.insert(0, {str(Path(__file__).resolve().parent.parent)!r}); "
          f"from ciddp.controller.render import _probe_scene; _probe_scene()")

_gl_status: tuple[bool, str] | None = None


class RenderError(Exception):
    """A video that cannot be made here: one line for the user."""


def _probe_backend(backend: str) -> str | None:
    """None if `backend` renders in a fresh interpreter, else the reason it does not."""
    env = dict(os.environ, MUJOCO_GL=backend)
    env.pop("PYOPENGL_PLATFORM", None)
    try:
        out = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True,
                             text=True, timeout=120)
    except (OSError, subprocess.SubprocessError) as err:
        return str(err)
    if out.returncode == 0:
        return None
    lines = [line for line in out.stderr.strip().splitlines() if line.strip()]
    return lines[-1] if lines else f"exit code {out.returncode}"


def _choose_backend() -> str:
    """Make sure mujoco will render headless; return the backend's name (or why there is none)."""
    chosen = os.environ.get("MUJOCO_GL")
    if chosen:
        return chosen  # the user's choice (or ours, made earlier): respected
    reasons = []
    for backend in HEADLESS_BACKENDS:
        reason = _probe_backend(backend)
        if reason is None:
            os.environ["MUJOCO_GL"] = backend
            if "mujoco" in sys.modules:
                _adopt_backend(backend)
            return backend
        reasons.append(f"{backend}: {reason}")
    return "none (" + "; ".join(reasons) + ")"


def _adopt_backend(backend: str) -> None:
    """Point an already-imported mujoco's renderer at a headless GL context class.

    mujoco reads MUJOCO_GL once, when first imported; when that happened before
    this module chose (e.g. the plant was imported first), its Renderer would use
    the windowed default (GLFW), which fails without a display."""
    import importlib

    from mujoco.rendering.classic import gl_context
    gl_context.GLContext = importlib.import_module(f"mujoco.{backend}").GLContext


def gl_available() -> tuple[bool, str]:
    """(True, backend) if offscreen rendering works in this process, else (False, why)."""
    global _gl_status
    if _gl_status is None:
        backend = "unknown"
        try:
            backend = _choose_backend()
            _probe_scene()
            _gl_status = (True, backend)
        except Exception as err:  # any GL failure means "no video here", with its reason
            _gl_status = (False, f"no offscreen OpenGL (MUJOCO_GL={backend}): "
                                 f"{type(err).__name__}: {err}. Install EGL (libegl1) or OSMesa "
                                 f"(libosmesa6) and set MUJOCO_GL=egl or osmesa")
    return _gl_status


def frame_indices(t: np.ndarray, fps: float) -> np.ndarray:
    """Plant rows to show at 1/fps intervals of simulated time: the last row at or before each frame time."""
    if len(t) == 0:
        return np.zeros(0, dtype=np.int64)
    frame_times = t[0] + np.arange(int(np.floor((t[-1] - t[0]) * fps + 1e-9)) + 1) / fps
    return np.clip(np.searchsorted(t, frame_times + 1e-12, side="right") - 1, 0, len(t) - 1)


def _default_plant(robot):
    from ciddp.controller.plant import MujocoPlant, PlantSettings
    return MujocoPlant(robot, PlantSettings(), seed=0)


def _side_camera(mujoco, robot):
    """A side view of the x-z plane (looking along +y, +x to the right), held at the robot
    file's fixed height so that a hop is seen as a hop; a 3-D robot is seen from a quarter
    (its sideways motion and its roll show too)."""
    height, distance = robot.drawing.camera_height, robot.drawing.camera_distance
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.lookat[:] = (0.0, 0.0, height)
    camera.distance, camera.azimuth, camera.elevation = distance, (90.0 if robot.dim == 2 else 135.0), (
        -4.0 if robot.dim == 2 else -15.0)
    return camera


def follow(camera, base) -> None:
    """Aim the camera at the base's ground position (base: (x, z) or (x, y, z), m): it follows the
    robot over the ground, never up and down, so heights stay readable."""
    camera.lookat[0] = base[0]
    if len(base) == 3:
        camera.lookat[1] = base[1]


FORCE_RGBA = np.array([0.9, 0.63, 0.0, 1.0], dtype=np.float32)  # the 3-D view's force colour
ARROW_WIDTH_M = 0.012
MIN_ARROW_M = 1e-3  # a contact without force (a foot in the air) gets no arrow


def add_arrows(mujoco, scene, origins: np.ndarray, vectors: np.ndarray) -> int:
    """Append an arrow geom to the scene for each (origin, vector) pair (m) longer than MIN_ARROW_M,
    while the scene has room; returns how many were drawn. The logged force, not MuJoCo's own
    contact visualisation: that would be the force of a re-run mj_forward, not of the run."""
    drawn = 0
    for origin, vector in zip(origins, vectors):
        if np.linalg.norm(vector) < MIN_ARROW_M or scene.ngeom >= scene.maxgeom:
            continue
        geom = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_ARROW, np.zeros(3), np.zeros(3), np.zeros(9), FORCE_RGBA)
        mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_ARROW, ARROW_WIDTH_M, origin, origin + vector)
        scene.ngeom += 1
        drawn += 1
    return drawn


def render_frames(trace: Trace, robot, fps: float = 30, width: int = 480, height: int = 360,
                  plant=None):
    """Yield RGB frames (height, width, 3 uint8) of the logged motion.

    `plant` is anything with .model, .data and .set_state(x) (planner coordinates
    in, qpos/qvel set and mj_forward called); default: the robot's MujocoPlant.
    `robot` is a planner.robot.Robot.
    """
    ok, reason = gl_available()
    if not ok:
        raise RenderError(reason)
    import mujoco
    plant = plant if plant is not None else _default_plant(robot)
    model = plant.model
    # The offscreen framebuffer bounds the image size; grow it rather than refuse.
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    camera = _side_camera(mujoco, robot)
    renderer = mujoco.Renderer(model, height, width)
    try:
        rows = frame_indices(trace.t, fps)
        bases = robot.points_along(trace.x[rows, :robot.nq])[robot.base_point]
        feet = contact_points(robot, trace.x[rows])
        arrows = force_vectors(trace.force[rows]) * FORCE_ARROW_M_PER_N
        for frame, (i, base) in enumerate(zip(rows, bases)):
            plant.set_state(trace.x[i])
            follow(camera, base)
            renderer.update_scene(plant.data, camera=camera)
            add_arrows(mujoco, renderer.scene, feet[frame], arrows[frame])
            # Shadows triple the cost of a frame under software GL (llvmpipe) and add little
            # to a side view of a planar robot.
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
            yield renderer.render()
    finally:
        renderer.close()  # explicitly: a renderer freed at interpreter exit can crash OSMesa


def render_video(trace: Trace, robot, path: str | os.PathLike, fps: float = 30,
                 width: int = 480, height: int = 360, plant=None, *, claimed: bool = False) -> int:
    """Render the logged motion to a GIF or MP4 file (chosen by suffix); return the frame count.

    Never overwrites `path`: it must be new, or (claimed=True) the empty file the
    caller claimed for it (controller.outputs.claim). Raises RenderError (one line) when it cannot."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise RenderError(f"{path}: video must end in .gif or .mp4")
    if path.exists() and not (claimed and path.is_file() and path.stat().st_size == 0):
        raise RenderError(f"{path}: already exists; not overwriting it")
    if suffix == ".mp4":
        make_writer = _mp4_writer(path, fps, width, height)  # fails early if imageio-ffmpeg is missing
    if trace.n_plant == 0:
        raise RenderError("the log holds no plant steps to render")
    frames = render_frames(trace, robot, fps, width, height, plant)
    if suffix == ".gif":
        return _write_gif(path, frames, fps, mode="wb" if claimed else "xb")
    return _write_mp4(path, make_writer, frames)


def _write_gif(path: Path, frames, fps: float, mode: str) -> int:
    from PIL import Image
    # Palette images: a third of the memory of RGB while the GIF is assembled.
    images = [Image.fromarray(frame).quantize(colors=255, method=Image.Quantize.MEDIANCUT)
              for frame in frames]
    duration_ms = max(20, int(round(1000 / fps)))  # GIF delays are in 10 ms units; browsers floor at 20
    with open(path, mode) as f:
        images[0].save(f, format="GIF", save_all=True, append_images=images[1:],
                       duration=duration_ms, loop=0)
    return len(images)


def _mp4_writer(path: Path, fps: float, width: int, height: int):
    try:
        import imageio_ffmpeg
    except ImportError:
        raise RenderError("writing MP4 needs imageio-ffmpeg (pip install imageio-ffmpeg); "
                          "or write a .gif") from None
    # macro_block_size=2: yuv420p needs even sizes; larger blocks would rescale 480x360.
    return lambda: imageio_ffmpeg.write_frames(str(path), (width, height), fps=fps,
                                               macro_block_size=2)


def _write_mp4(path: Path, make_writer, frames) -> int:
    writer = make_writer()
    writer.send(None)  # the generator's priming step
    n = 0
    try:
        for frame in frames:
            writer.send(np.ascontiguousarray(frame))
            n += 1
    except BaseException:
        writer.close()
        path.unlink(missing_ok=True)  # no half-written video left behind
        raise
    writer.close()
    return n
