"""Warp, initialised once and quietly: its start-up banner, module-load lines and the native
"CUDA driver not found" notice are hidden unless ``--verbose`` (SOFTTRACK_VERBOSE=1) is set.
Errors are never hidden: Warp's log stays at ERROR and a failed initialisation raises."""

from __future__ import annotations

import os
import sys

_ready = False


def verbose() -> bool:
    return os.environ.get("SOFTTRACK_VERBOSE") == "1"


def init_warp():
    """``import warp``, configured and initialised; returns the module."""
    global _ready
    import warp as wp

    if _ready:
        return wp
    wp.config.log_level = wp.LOG_INFO if verbose() else wp.LOG_ERROR
    if verbose():
        wp.init()
    else:
        # the CUDA-driver notice is printed by Warp's native library straight to file descriptor 2
        sys.stderr.flush()
        saved = os.dup(2)
        try:
            with open(os.devnull, "w") as null:
                os.dup2(null.fileno(), 2)
                wp.init()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
    _ready = True
    return wp
