"""Headless rendering that works without setup, and frames for videos.

MuJoCo picks its OpenGL platform once, from ``MUJOCO_GL``, when ``mujoco`` is first imported;
unset, it uses GLFW, which needs a display. :func:`select_gl_platform` runs when ``xgo_gym`` is
imported (before it imports MuJoCo): with ``MUJOCO_GL`` unset and no display, it selects EGL, or
OSMesa where EGL's library is missing. A ``MUJOCO_GL`` the user set always wins. If rendering still
cannot start, :func:`renderer` raises one :class:`~xgo_gym.errors.RenderError` that names the
Debian packages to install; :func:`viewer` (``render_mode="human"``, ``xgo-gym serve --viewer``)
raises one where there is no display for its window, instead of GLFW aborting the process. (A script that imports ``mujoco`` before ``xgo_gym`` has fixed the
platform already: set ``MUJOCO_GL=egl`` yourself there.)
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import platform
import sys
from collections.abc import Callable, Mapping, MutableMapping

from xgo_gym.errors import RenderError

#: What to install when no headless OpenGL platform works.
DEBIAN_PACKAGES = "libegl1 libegl-mesa0 (EGL, the default) or libosmesa6 (OSMesa, MUJOCO_GL=osmesa)"
_LIBRARIES = {"egl": ("EGL", "libEGL.so.1"), "osmesa": ("OSMesa", "libOSMesa.so.8")}
#: Set when MUJOCO_GL was chosen after MuJoCo had been imported (and had chosen GLFW already).
_late: list[str] = []


def _loadable(platform_name: str) -> bool:
    name, soname = _LIBRARIES[platform_name]
    if ctypes.util.find_library(name):
        return True
    try:
        ctypes.CDLL(soname)
    except OSError:
        return False
    return True


def select_gl_platform(
    environ: MutableMapping[str, str] = os.environ,
    system: str | None = None,
    loadable: Callable[[str], bool] = _loadable,
) -> str | None:
    """Set ``MUJOCO_GL`` for a headless Linux machine, unless it is set already or a display is
    there; returns the platform chosen (``None``: left as it was). A ``MUJOCO_GL`` naming a headless
    platform whose library is missing is a :class:`RenderError` at once."""
    chosen = environ.get("MUJOCO_GL", "").lower().strip()
    if chosen in _LIBRARIES and not loadable(chosen):
        # MuJoCo's own import would fail on it with an AttributeError from deep inside PyOpenGL.
        raise RenderError(
            f"MUJOCO_GL={chosen} but {_LIBRARIES[chosen][1]} is not installed: install {DEBIAN_PACKAGES}, "
            "or unset MUJOCO_GL to let xgo_gym choose"
        )
    if "MUJOCO_GL" in environ or (system or platform.system()) != "Linux" or _has_display(environ):
        return None
    for candidate in ("egl", "osmesa"):
        if loadable(candidate):
            # Still right for subprocesses (vector env workers) when this process is too late.
            environ["MUJOCO_GL"] = candidate
            if "mujoco" in sys.modules:
                _late.append(candidate)
            if candidate == "osmesa":
                environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
            return candidate
    return None


def _has_display(environ: Mapping[str, str]) -> bool:
    return bool(environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY"))


def renderer(model, width: int, height: int):
    """A ``mujoco.Renderer``, or a :class:`RenderError` saying what to install or set."""
    import mujoco

    try:
        return mujoco.Renderer(model, height=height, width=width)
    except Exception as exc:  # GLFW without a display, a missing EGL/OSMesa library, a bad driver
        if _late:
            raise RenderError(
                "MuJoCo cannot render here: it was imported before xgo_gym, with MUJOCO_GL unset, and "
                f"chose GLFW, which needs a display; set MUJOCO_GL={_late[0]} before importing mujoco "
                "(or import xgo_gym first)"
            ) from None
        chosen = os.environ.get("MUJOCO_GL") or "unset (GLFW, which needs a display)"
        raise RenderError(
            f"MuJoCo cannot render here (MUJOCO_GL {chosen}: {str(exc).strip() or type(exc).__name__}); "
            f"on a headless Debian or Ubuntu machine install {DEBIAN_PACKAGES}"
        ) from None


def viewer(model, data, environ: Mapping[str, str] = os.environ, system: str | None = None):
    """MuJoCo's passive viewer window on ``model`` and ``data``, or a :class:`RenderError` where it
    cannot open one.

    On Linux without a display, GLFW's failure inside ``launch_passive`` aborts the whole process
    (a C assertion, not a Python exception): a headless machine asking for ``render_mode="human"``,
    as Gymnasium's ``check_env`` does for every mode in the metadata, would lose everything.
    """
    if (system or platform.system()) == "Linux" and not _has_display(environ):
        raise RenderError(
            "render_mode='human' opens a window, and this machine has no display (DISPLAY and "
            "WAYLAND_DISPLAY are unset): use render_mode='rgb_array' for frames, or run where a "
            "display is"
        )
    import mujoco.viewer

    try:
        return mujoco.viewer.launch_passive(model, data)
    except Exception as exc:  # a display that refuses the window, macOS outside mjpython
        raise RenderError(f"MuJoCo's viewer cannot open a window here: {exc}") from None
