"""Worker processes for the batch commands (ingest, build-vm)."""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
import threading

from .errors import ConfigError


def pool_context(preload: str = "egonav_data.ingest") -> mp.context.BaseContext:
    """How worker processes start: `EGONAV_MP_START` (fork, forkserver, spawn) if set; else
    fork where it is safe and cheap (Linux, no other Python thread running: the workers start
    at once with the pipeline already imported), else forkserver, else spawn."""
    methods = mp.get_all_start_methods()
    chosen = os.environ.get("EGONAV_MP_START", "")
    if chosen:
        if chosen not in methods:
            raise ConfigError(
                f"EGONAV_MP_START={chosen!r} is not a start method here; use one of {methods}"
            )
        return mp.get_context(chosen)
    if sys.platform.startswith("linux") and threading.active_count() == 1:
        return mp.get_context("fork")
    if "forkserver" in methods:
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload([preload])
        return ctx
    return mp.get_context("spawn")
