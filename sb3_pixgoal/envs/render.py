"""One fast offscreen renderer, shared by every pixel goal env.

``mujoco.Renderer`` with shadows, reflections and skybox off renders a 64x64 frame in about a millisecond
on a CPU (Mesa llvmpipe), against 20-30 ms for dm_control's default ``physics.render``.
"""

import atexit
import os
import weakref

# Headless: EGL is the backend that works with Mesa on CPU-only machines; it must be chosen before mujoco is imported.
os.environ.setdefault("MUJOCO_GL", "egl")

from typing import Any

import numpy as np

_GL_HINT = (
    "set MUJOCO_GL=egl (and install libegl1 / libgl1-mesa-dri, e.g. `apt-get install libegl1 libgl1-mesa-dri`) "
    "before importing mujoco; osmesa and glfw need extra system libraries or a display"
)


def gl_error(what: str, error: Exception) -> RuntimeError:
    """
    The error to raise when a GL backend fails, naming the fix.

    :param what: What failed (e.g. "import mujoco").
    :param error: The original exception.
    :return: A RuntimeError to raise ``from error``.
    """
    return RuntimeError(f"Could not {what} with MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}: {error}. Fix: {_GL_HINT}.")


try:
    import mujoco
except Exception as error:  # mujoco picks its GL backend at import time and fails there on a bad MUJOCO_GL
    raise gl_error("import mujoco", error) from error

_LIVE_RENDERERS: "weakref.WeakSet[FastRenderer]" = weakref.WeakSet()


def _close_all() -> None:
    for renderer in list(_LIVE_RENDERERS):
        renderer.close()


#: Geom/site group that :class:`FastRenderer` never draws: task markers (targets) are moved here to hide them.
HIDDEN_GROUP = 5


class FastRenderer:
    """
    Offscreen RGB renderer on top of ``mujoco.Renderer`` with the expensive effects turned off.

    :param model: The MuJoCo model (``physics.model.ptr`` for dm_control).
    :param image_size: Height and width of the square frame, in pixels.
    :param camera: A camera name or id of the model, or a dict of ``mujoco.MjvCamera`` free-camera fields
        (``lookat``, ``distance``, ``azimuth``, ``elevation``).
    :param shadows: Render shadows (off by default: they cost time and move with the light, not the task).
    :param reflections: Render floor reflections (off by default).
    :param skybox: Render the skybox (off by default; a plain background).
    :param numslices: Slices of built-in spheres/capsules/cylinders (MuJoCo's default 28 is invisible at 64x64 and
        makes llvmpipe vertex-bound: 12 renders a reacher frame about 3x faster).
    """

    def __init__(
        self,
        model: "mujoco.MjModel",
        image_size: int,
        camera: str | int | dict[str, Any] = -1,
        shadows: bool = False,
        reflections: bool = False,
        skybox: bool = False,
        numslices: int = 12,
    ) -> None:
        # The offscreen buffer must be at least as large as the frame.
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, image_size)
        model.vis.global_.offheight = max(model.vis.global_.offheight, image_size)
        # Built-in meshes are tessellated when the GL context is made, so set their resolution first.
        model.vis.quality.numslices = numslices
        model.vis.quality.numstacks = max(4, numslices // 2)
        try:
            self._renderer = mujoco.Renderer(model, image_size, image_size)
        except Exception as error:
            raise gl_error("create an OpenGL context", error) from error
        if not _LIVE_RENDERERS:
            # mujoco registers eglTerminate at exit when it opens the display (first context); hooks run last-in
            # first-out, so contexts registered after it are freed while EGL is still up (no errors at exit).
            atexit.unregister(_close_all)
            atexit.register(_close_all)
        _LIVE_RENDERERS.add(self)
        self.image_size = image_size
        scene = self._renderer.scene
        scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
        scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = reflections
        scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = skybox
        self.option = mujoco.MjvOption()
        self.option.geomgroup[HIDDEN_GROUP] = 0
        self.option.sitegroup[HIDDEN_GROUP] = 0
        self.camera: str | int | mujoco.MjvCamera
        if isinstance(camera, dict):
            self.camera = mujoco.MjvCamera()
            self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
            for key, value in camera.items():
                if key == "lookat":
                    self.camera.lookat[:] = value
                else:
                    setattr(self.camera, key, value)
        else:
            self.camera = camera

    def render(self, data: "mujoco.MjData") -> np.ndarray:
        """
        Render the current state (kinematics must be up to date, e.g. after ``mujoco.mj_forward``).

        :param data: The MuJoCo data to draw.
        :return: A fresh channel-first ``uint8`` array of shape ``(3, image_size, image_size)``.
        """
        self._renderer.update_scene(data, camera=self.camera, scene_option=self.option)
        return np.ascontiguousarray(self._renderer.render().transpose(2, 0, 1))

    def close(self) -> None:
        """Free the GL context (idempotent)."""
        self._renderer.close()


def hide_geom(model: "mujoco.MjModel", geom: str | int) -> None:
    """
    Hide a geom (e.g. a dm_control target sphere) from :class:`FastRenderer`: group off and fully transparent.

    :param model: The MuJoCo model.
    :param geom: The geom's name or id.
    """
    geom_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, geom) if isinstance(geom, str) else geom
    model.geom_group[geom_id] = HIDDEN_GROUP
    model.geom_matid[geom_id] = -1
    model.geom_rgba[geom_id] = 0.0


def set_geom_rgba(model: "mujoco.MjModel", geom: str | int, rgba: tuple[float, float, float, float]) -> None:
    """
    Give a geom a plain colour (dropping its material), for contrast in small frames; visual only.

    :param model: The MuJoCo model.
    :param geom: The geom's name or id.
    :param rgba: The colour.
    """
    geom_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, geom) if isinstance(geom, str) else geom
    model.geom_matid[geom_id] = -1
    model.geom_rgba[geom_id] = rgba


def hide_site(model: "mujoco.MjModel", name: str) -> None:
    """
    Hide a site (e.g. FetchReach's ``target0`` marker) from :class:`FastRenderer`.

    :param model: The MuJoCo model.
    :param name: The site's name.
    """
    site_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name)
    model.site_group[site_id] = HIDDEN_GROUP
    model.site_rgba[site_id] = 0.0
