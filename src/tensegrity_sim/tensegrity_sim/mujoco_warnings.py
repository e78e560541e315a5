"""MuJoCo warnings into Python logging instead of a MUJOCO_LOG.TXT in the working directory.

MuJoCo's default warning handler appends every warning (e.g. simulation instability) to
``MUJOCO_LOG.TXT`` in the current directory, which litters source trees and results folders.
:func:`route_warnings` replaces it, once per process, with a handler that logs to the
``mujoco`` logger; the physics still detects instability from ``MjData.warning`` counters.
"""

from __future__ import annotations

import logging

import mujoco

LOGGER = logging.getLogger("mujoco")
_installed = False


def _warn(message: str) -> None:
    LOGGER.warning("MuJoCo: %s", message.strip())


def route_warnings() -> None:
    """Send MuJoCo warnings to the ``mujoco`` logger (idempotent)."""
    global _installed
    if not _installed:
        mujoco.set_mju_user_warning(_warn)
        _installed = True
