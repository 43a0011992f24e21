"""segwalk_mjx: GPU-batched sweeps of a segmented multi-legged robot on MuJoCo MJX."""

import ctypes.util
import os

__version__ = "0.1.0"


def ensure_gl_backend():
    """Pick an offscreen OpenGL backend for MuJoCo's renderer when none is chosen and no display.

    OSMesa where its library exists (CPU; ``apt-get install libosmesa6``), else EGL (GPU
    machines). Must run before ``mujoco`` is first imported; importing this package does it.
    """
    if "MUJOCO_GL" in os.environ or os.environ.get("DISPLAY"):
        return
    if ctypes.util.find_library("OSMesa"):
        backend = "osmesa"
    elif ctypes.util.find_library("EGL"):
        backend = "egl"
    else:
        return
    os.environ["MUJOCO_GL"] = backend
    os.environ.setdefault("PYOPENGL_PLATFORM", backend)


ensure_gl_backend()
