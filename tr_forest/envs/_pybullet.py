"""``import pybullet`` without its banner.

pybullet's C extension prints ``pybullet build time: <date>`` (to the C-level stderr) when it is first imported, so every
command of the package (``tr-forest difficulty``, every recipe) would start with a line that says nothing to the
user. ``tr_forest/envs/__init__.py`` calls :func:`import_pybullet` before any module of the package imports
pybullet; their own ``import pybullet as p`` then finds the module already loaded and prints nothing.
"""

from __future__ import annotations

import ctypes
import os
import sys


def _flush_c_streams() -> None:
    # C stdio buffers in libc (stdout fully when it is a pipe or a file): flush while the descriptors still point
    # at /dev/null, or the banner reaches the real stream later, at the next flush or at exit
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # pragma: no cover - a libc without fflush by name
        pass


def import_pybullet():
    """The ``pybullet`` module, imported with the C-level stdout and stderr (file descriptors 1 and 2) sent to
    ``os.devnull`` while the extension loads, so its build-time banner is not printed. Python's ``sys.stdout``
    and ``sys.stderr`` are flushed first and left as they are. A second call (or pybullet already imported) just
    returns the module."""
    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    fds = (1, 2)
    try:
        for stream in (sys.stdout, sys.stderr):
            if stream is not None:
                stream.flush()
        saved = [os.dup(fd) for fd in fds]
    except OSError:  # no usable descriptor (a closed stdout): a plain import, banner included
        import pybullet

        return pybullet
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd in fds:
            os.dup2(devnull, fd)
        try:
            import pybullet
        finally:
            _flush_c_streams()
            for fd, copy in zip(fds, saved):
                os.dup2(copy, fd)
    finally:
        os.close(devnull)
        for copy in saved:
            os.close(copy)
    return pybullet
