"""Headless OpenGL backend selection and the process's one GL context.

MuJoCo picks its GL backend from ``MUJOCO_GL`` when ``mujoco`` is first imported, so
:func:`choose_default_backend` runs from ``envsim/__init__.py`` before anything imports MuJoCo.
When the user has not set ``MUJOCO_GL`` we choose ``egl`` (Mesa's llvmpipe or a GPU driver)
and fall back to ``osmesa`` when no EGL library can be loaded.

The context itself is created lazily, in the process that renders, on first use: a context
inherited through ``fork`` (a Ray worker, a multiprocessing child) is never reused, because GL
state does not survive a fork. All renderers of a process share the one context.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import threading
from typing import Any

BACKENDS = ("egl", "osmesa")
"""Headless backends we support (``glfw`` also works on a desktop with a display)."""

PACKAGES = {
    "egl": "libegl1 libegl-mesa0 libgl1-mesa-dri (Mesa EGL; or your GPU's EGL driver)",
    "osmesa": "libosmesa6 (Mesa OSMesa, software rendering)",
}

_LIBS = {"egl": "EGL", "osmesa": "OSMesa"}

_lock = threading.Lock()
_context: Any = None
_context_pid: int | None = None
_chosen_by_us = False


class GLBackendError(RuntimeError):
    """No headless OpenGL backend could be loaded; the message says what to install."""


def _loadable(backend: str) -> bool:
    name = ctypes.util.find_library(_LIBS[backend])
    if name is None:
        return False
    try:
        ctypes.CDLL(name)
    except OSError:
        return False
    return True


def choose_default_backend() -> str:
    """Set ``MUJOCO_GL`` (and ``PYOPENGL_PLATFORM``) when the user has not; return it."""
    global _chosen_by_us
    backend = os.environ.get("MUJOCO_GL", "").strip().lower()
    if not backend:
        backend = "egl" if _loadable("egl") or not _loadable("osmesa") else "osmesa"
        os.environ["MUJOCO_GL"] = backend
        _chosen_by_us = True
    if backend not in (*BACKENDS, "glfw", "disable", "disabled", "off"):
        raise _error(f"unsupported value; allowed: {', '.join(BACKENDS)} (or glfw with a display)")
    if backend in BACKENDS:
        os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    return backend


def backend() -> str:
    """The backend this process renders with (the value of ``MUJOCO_GL``)."""
    return os.environ.get("MUJOCO_GL", "").strip().lower()


def _error(reason: str) -> GLBackendError:
    want = backend() or "<unset>"
    how = "; ".join(f"{b}: apt-get install {PACKAGES[b]}" for b in BACKENDS)
    src = "chosen by envsim" if _chosen_by_us else "set by you"
    return GLBackendError(
        f"cannot create a headless OpenGL context with MUJOCO_GL={want!r} ({src}): {reason}. "
        f"Supported headless backends: {', '.join(BACKENDS)} (MUJOCO_GL=egl is the default, "
        f"MUJOCO_GL=osmesa the software fallback). Install one: {how}."
    )


def context() -> Any:
    """The process's GL context, created on first call and made current.

    Raises :class:`GLBackendError` when ``MUJOCO_GL`` names an unsupported backend or the
    backend's libraries cannot be loaded or initialised.
    """
    global _context, _context_pid
    with _lock:
        pid = os.getpid()
        if _context is not None and _context_pid == pid:
            _context.make_current()
            return _context
        name = backend()
        if name not in (*BACKENDS, "glfw"):
            raise _error(f"unsupported value; allowed: {', '.join(BACKENDS)} (or glfw)")
        if name in BACKENDS and not _loadable(name):
            raise _error(f"the {_LIBS[name]} library is not installed")
        try:
            if name == "egl":
                from mujoco.egl import GLContext
            elif name == "osmesa":
                from mujoco.osmesa import GLContext
            else:
                from mujoco.glfw import GLContext
            # The size only matters for OSMesa's default buffer; we render into MuJoCo's own
            # offscreen framebuffer.
            ctx = GLContext(64, 64)
            ctx.make_current()
        except GLBackendError:
            raise
        except Exception as e:  # any backend failure becomes one clear error
            raise _error(f"{type(e).__name__}: {e}") from e
        _context, _context_pid = ctx, pid
        return ctx
