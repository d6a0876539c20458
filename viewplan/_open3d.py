"""Import Open3D (lazily) on machines without the system libusb.

Open3D's wheels link ``libusb-1.0.so.0``; a fresh machine without the Debian
package fails at ``import open3d``.  The ``libusb-package`` wheel ships the
library, and loading it globally first satisfies the dynamic linker, so a
pip-only set-up works.  Every module that needs Open3D imports it from here.

``o3d`` is a proxy that imports Open3D on first attribute access, so that
importing the pipeline (for example a fully cached rerun, which casts no ray)
does not pay Open3D's import time.
"""

from __future__ import annotations

import ctypes
import os

os.environ.setdefault("OPEN3D_DISABLE_WEB_VISUALIZER", "true")


def _preload_libusb() -> None:
    try:
        ctypes.CDLL("libusb-1.0.so.0", mode=ctypes.RTLD_GLOBAL)
        return
    except OSError:
        pass
    try:
        import libusb_package  # type: ignore[import-untyped]
    except ImportError:  # pragma: no cover - dependency declared in pyproject
        return
    path = libusb_package.get_library_path()
    if path is not None:
        ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)


class _LazyOpen3D:
    """Stands for the ``open3d`` module; the first attribute access imports it."""

    _module = None

    def __getattr__(self, name: str):
        if _LazyOpen3D._module is None:
            _preload_libusb()
            import open3d

            _LazyOpen3D._module = open3d
        return getattr(_LazyOpen3D._module, name)


o3d = _LazyOpen3D()

__all__ = ["o3d"]
