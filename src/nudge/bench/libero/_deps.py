"""The optional LIBERO stack: one place that imports it and says how to install it.

``MUJOCO_GL`` must be set before MuJoCo is first imported; off-screen rendering here uses
EGL (``MUJOCO_GL=egl``, software Mesa where no GPU driver is present), so it is the
default when the variable is unset.

robosuite logs three warnings when it is imported without a private macro file ("No
private macro file found!", "It is recommended to use a private macro file", "To setup,
run: ..."): the benchmark needs none (its settings are robosuite's defaults), so this
module, imported with :mod:`nudge.bench.libero`, drops those three records from
robosuite's logger (:data:`QUIET_ROBOSUITE`); its other messages still show.
"""

from __future__ import annotations

import logging
import os

INSTALL_HINT = 'pip install -e ".[libero]" (from a checkout)'
ROBOSUITE_LOGGER = "robosuite_logs"
#: the starts of robosuite's import-time messages about a private macro file (dropped)
QUIET_ROBOSUITE = ("No private macro file found", "It is recommended to use a private macro file",
                   "To setup, run: python")


class _NoMacroFileWarnings(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.getMessage()).startswith(QUIET_ROBOSUITE)


def _quiet_robosuite() -> None:
    logger = logging.getLogger(ROBOSUITE_LOGGER)
    if not any(isinstance(f, _NoMacroFileWarnings) for f in logger.filters):
        logger.addFilter(_NoMacroFileWarnings())


_quiet_robosuite()


def require_libero():
    """Import LIBERO (and robosuite, MuJoCo); a missing extra raises a one-line ImportError."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        import libero.libero  # noqa: F401
        import mujoco  # noqa: F401
        import robosuite  # noqa: F401
    except ImportError as e:  # pragma: no cover - exercised in the core env
        raise ImportError(f"nudge.bench.libero needs LIBERO, which is not installed ({e.name or e}): "
                          f"{INSTALL_HINT}") from None
    from libero.libero import benchmark, get_libero_path
    from libero.libero.envs import OffScreenRenderEnv

    return benchmark, get_libero_path, OffScreenRenderEnv
