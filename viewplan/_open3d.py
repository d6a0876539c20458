"""Import Open3D on machines without the system libusb.

Open3D's wheels link ``libusb-1.0.so.0``; a fresh machine without the Debian
package fails at ``import open3d``.  The ``libusb-package`` wheel ships the
library, and loading it globally first satisfies the dynamic linker, so a
pip-only set-up works.  Every module that needs Open3D imports it from here.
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


_preload_libusb()

import open3d as o3d  # noqa: E402

__all__ = ["o3d"]
