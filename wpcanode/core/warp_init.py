"""Warp start-up without a false alarm: on a machine with no NVIDIA driver Warp's native library
prints "Warp CUDA warning: Could not find or load the NVIDIA CUDA driver" on every start, which on a
CPU-only machine is the expected state, not a problem. ``init_warp`` starts Warp with the native
stderr captured and passes every other line on."""

from __future__ import annotations

import os
import sys
import tempfile

import warp as wp

NO_DRIVER_NOTICE = "Could not find or load the NVIDIA CUDA driver"
_started = False


def init_warp() -> None:
    """wp.init(), once per process, with the no-driver notice dropped (every other line kept)."""
    global _started
    if _started:
        return
    sys.stderr.flush()
    with tempfile.TemporaryFile() as captured:
        saved = os.dup(2)
        os.dup2(captured.fileno(), 2)
        try:
            wp.init()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        captured.seek(0)
        text = captured.read().decode(errors="replace")
    sys.stderr.write("".join(line for line in text.splitlines(keepends=True) if NO_DRIVER_NOTICE not in line))
    _started = True
