"""Worker processes for the batch commands (ingest, build-vm)."""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
import sys
import threading
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

from tqdm import tqdm

from ..errors import ConfigError


def pool_context(
    preload: str = "egonav_data.pipeline.ingest", fork_ok: bool = True
) -> mp.context.BaseContext:
    """How worker processes start: `EGONAV_MP_START` (fork, forkserver, spawn) if set; else
    fork where it is safe and cheap (Linux, no other Python thread running: the workers start
    at once with the pipeline already imported, and the caller has no `fork_ok=False` state
    such as a loaded model's thread pools), else forkserver, else spawn."""
    methods = mp.get_all_start_methods()
    chosen = os.environ.get("EGONAV_MP_START", "")
    if chosen:
        if chosen not in methods:
            raise ConfigError(
                f"EGONAV_MP_START={chosen!r} is not a start method here; use one of {methods}"
            )
        return mp.get_context(chosen)
    if fork_ok and sys.platform.startswith("linux") and threading.active_count() == 1:
        return mp.get_context("fork")
    if "forkserver" in methods:
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload([preload])
        return ctx
    return mp.get_context("spawn")


R = TypeVar("R")


def map_in_processes(
    fn: Callable[..., R],
    calls: Sequence[tuple[Any, ...]],
    workers: int,
    preload: str,
    failed: Callable[[int, BaseException], R],
    progress: bool = False,
    fork_ok: bool = True,
) -> list[R]:
    """`fn(*call)` for every call, `workers` at a time in processes, results in call order.

    A call whose process died (killed, out of memory) gets `failed(index, exception)`.
    """
    results: dict[int, R] = {}
    ctx = pool_context(preload, fork_ok)
    with cf.ProcessPoolExecutor(min(workers, len(calls)), mp_context=ctx) as pool:
        futs = {pool.submit(fn, *call): k for k, call in enumerate(calls)}
        for fut in tqdm(
            cf.as_completed(futs),
            total=len(futs),
            disable=not progress,
            desc="recordings",
            unit="rec",
        ):
            k = futs[fut]
            try:
                results[k] = fut.result()
            except Exception as exc:
                results[k] = failed(k, exc)
    return [results[k] for k in range(len(calls))]
