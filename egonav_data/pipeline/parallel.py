"""Worker processes for the batch commands (ingest, build-vm, the ETH/UCY benchmark).

`map_in_processes` runs calls in a few worker processes of its own. A call whose process dies
(killed, out of memory) is reported alone, and a new process takes the rest.

Interrupts. Ctrl-C (SIGINT) or SIGTERM (a scheduler's stop; the commands turn it into
KeyboardInterrupt) in the caller stops every worker within `STOP_GRACE_S` and a little: each
worker unwinds its call as Ctrl-C would, so that the atomic writes remove their temporaries,
and exits; one still running after the grace is killed. A worker takes SIGINT and SIGTERM sent
to it directly (a terminal's Ctrl-C reaches the whole process group) the same way, without a
traceback. In a worker the two signals stay blocked in every thread it starts but one, which
waits for them and passes them on to the main thread (`_WAKE`): the main thread is woken even
from a blocking call, whichever thread the kernel would have picked. (Threads that were there
before, as a forkserver's child has, take them through the same handler; the caller sends
SIGTERM again every 50 ms until the worker is gone, so that one reaches the waiting thread.)
An interrupt swallowed on its way (raised in a finalizer, which Python only reports) is raised
again.

Threads. Each worker holds numpy's BLAS (OpenBLAS) to its share of the cores, cores / workers.
Left at all cores, each process's BLAS threads spin-wait between the small products the stages
make, and took the cores from the other workers: two synthetic walks side by side took 9.1 and
13.3 s against 6.2 and 6.8 s held to one thread each (6.5-7.1 s for one alone, either way).
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import pickle
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from types import FrameType
from typing import Any, TypeVar

from tqdm import tqdm

from ..errors import ConfigError

STOP_GRACE_S = 1.5
"""How long stopped workers get to unwind their call before they are killed."""
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_WAKE = signal.SIGUSR1
"""What a worker's watcher thread sends its main thread for a stop signal."""
_INTERRUPTED_EXIT = 130  # a worker's exit status after it unwound an interrupt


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


class WorkerDied(RuntimeError):
    """A worker process ended while it ran a call (killed, out of memory, a crash)."""


class PrerequisiteFailed(RuntimeError):
    """A call was not run: a call it waits for (`map_in_processes`' `after`) failed."""


class _Stop(KeyboardInterrupt):
    """Raised in a worker's main thread by a stop signal: its call unwinds as under Ctrl-C."""


_stopping = False
"""Whether this worker is stopping (or done): later signals then do nothing."""


def _on_wake(signum: int, frame: FrameType | None) -> None:
    """The first stop unwinds the call; later ones do nothing, so that they cannot cut the
    unwinding (the removal of a temporary) short."""
    global _stopping
    if not _stopping:
        _stopping = True
        raise _Stop("interrupted")


def _watch(main: int) -> None:
    """The one thread that takes the stop signals: each wakes the main thread."""
    while True:
        signal.sigwait(STOP_SIGNALS)
        signal.pthread_kill(main, _WAKE)


def _rearm(previous: Callable[[Any], object]) -> Callable[[Any], object]:
    """An unraisable hook that raises a swallowed stop again, from a timer thread a moment
    later (it cannot be raised from within the hook)."""

    def hook(unraisable: Any) -> None:
        global _stopping
        if not isinstance(unraisable.exc_value, _Stop):
            previous(unraisable)
            return
        _stopping = False
        main = threading.main_thread().ident or 0
        threading.Timer(0.01, signal.pthread_kill, (main, _WAKE)).start()

    return hook


def cores_a_worker(workers: int) -> int:
    """Each of `workers` processes' share of the cores, at least one."""
    return max(1, (os.cpu_count() or 1) // max(1, workers))


def _serve(fn: Callable[..., Any], conn: Connection, threads: int) -> None:
    """A worker's life: calls from `conn` until it is closed or sends None; numpy's BLAS held
    to `threads` threads (the module's docstring)."""
    global _stopping
    from threadpoolctl import threadpool_limits

    threadpool_limits(threads, user_api="blas")  # for the process's life
    # blocked here, and so in every thread started from here (forked children start with
    # them blocked already: `_start`)
    signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    for s in (_WAKE, *STOP_SIGNALS):  # the stop signals too, for threads that started
        signal.signal(s, _on_wake)  # before (a forkserver's child has some): never a kill
    sys.unraisablehook = _rearm(sys.unraisablehook)
    threading.Thread(target=_watch, args=(threading.get_ident(),), daemon=True).start()
    try:
        while True:
            try:
                job = conn.recv()
            except EOFError:
                break
            if job is None:
                break
            k, args = job
            try:
                reply: tuple[int, bool, Any] = (k, True, fn(*args))
            except Exception as exc:
                reply = (k, False, _portable(exc))
            try:
                conn.send(reply)
            except Exception as exc:  # a result that does not pickle
                conn.send((k, False, _portable(exc)))
        _stopping = True  # done: a signal now has nothing to stop
    except KeyboardInterrupt:
        os._exit(_INTERRUPTED_EXIT)  # unwound; no traceback, no atexit work


def _portable(exc: Exception) -> Exception:
    """The exception itself where it survives pickling, else its text in a RuntimeError."""
    try:
        pickle.loads(pickle.dumps(exc))
    except Exception:
        return RuntimeError(f"{type(exc).__name__}: {exc}")
    return exc


@contextlib.contextmanager
def _signals_blocked() -> Iterator[None]:
    """SIGINT and SIGTERM held back while a worker starts: a forked child inherits the mask
    and takes the signals only once its watcher is in place; the caller gets any that came
    meanwhile right after."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


@dataclass
class _Worker:
    process: mp.process.BaseProcess
    conn: Connection
    call: int | None = None
    """The index of the call it runs, None while idle."""
    ended: bool = False
    """Whether it was told to end (sent None)."""


def _start(ctx: mp.context.BaseContext, fn: Callable[..., Any], threads: int) -> _Worker:
    ours, theirs = ctx.Pipe()
    with _signals_blocked():
        proc = ctx.Process(target=_serve, args=(fn, theirs, threads))  # type: ignore[attr-defined]
        proc.start()
    theirs.close()
    return _Worker(proc, ours)


def _ignore(signum: int, frame: FrameType | None) -> None:
    """Signals while the workers are stopped: the stop is under way."""


def _stop_all(workers: list[_Worker]) -> None:
    """Stop every worker: SIGTERM (each unwinds its call), then SIGKILL after the grace."""
    ignored = {}
    if threading.current_thread() is threading.main_thread():
        ignored = {s: signal.signal(s, _ignore) for s in STOP_SIGNALS}
    try:
        deadline = time.monotonic() + STOP_GRACE_S
        while time.monotonic() < deadline:
            alive = [w for w in workers if w.process.is_alive()]
            if not alive:
                break
            for w in alive:  # again and again: one may reach a thread that cannot wake it
                with contextlib.suppress(ProcessLookupError):
                    os.kill(w.process.pid or 0, signal.SIGTERM)
            wait([w.process.sentinel for w in alive], timeout=0.05)
        for w in workers:
            if w.process.is_alive():
                w.process.kill()
                w.process.join()
            w.conn.close()
    finally:
        for s, handler in ignored.items():
            signal.signal(s, handler)


@contextlib.contextmanager
def _signal_wakeup() -> Iterator[list[socket.socket]]:
    """A socket that any signal makes readable, whichever thread the kernel gave it to: the
    pool's wait includes it, so that the caller's handler runs at once (outside the main
    thread, where no handler runs, there is none)."""
    if threading.current_thread() is not threading.main_thread():
        yield []
        return
    r, w = socket.socketpair()
    r.setblocking(False)
    w.setblocking(False)
    old = signal.set_wakeup_fd(w.fileno(), warn_on_full_buffer=False)
    try:
        yield [r]
    finally:
        signal.set_wakeup_fd(old)
        r.close()
        w.close()


R = TypeVar("R")


def map_in_processes(
    fn: Callable[..., R],
    calls: Sequence[tuple[Any, ...]],
    workers: int,
    preload: str,
    failed: Callable[[int, BaseException], R],
    progress: bool = False,
    fork_ok: bool = True,
    after: Sequence[Sequence[int]] | None = None,
) -> list[R]:
    """`fn(*call)` for every call, `workers` at a time in processes, results in call order.

    Calls start in their order, but a call k with `after[k]` (indices of earlier calls)
    starts only once those have returned; a worker with no call ready waits. A call that
    raised, or whose process died (killed, out of memory: a `WorkerDied`), gets
    `failed(index, exception)`; the other calls go on in a new process, and those waiting
    for it get `failed(index, PrerequisiteFailed(...))` without being run. An interrupt
    (KeyboardInterrupt in the caller) stops every worker before it propagates (see the
    module's docstring).
    """
    if not calls:
        return []
    needs = [list(a) for a in after] if after is not None else [[] for _ in calls]
    if len(needs) != len(calls):
        raise ConfigError(f"after names {len(needs)} calls' prerequisites for {len(calls)} calls")
    for k, ks in enumerate(needs):
        if any(not 0 <= j < k for j in ks):
            raise ConfigError(f"call {k} waits for {ks}: a call can wait only for earlier calls")
    ctx = pool_context(preload, fork_ok)
    pending = list(range(len(calls)))
    results: dict[int, R] = {}
    done: set[int] = set()  # returned
    pool: list[_Worker] = []
    threads = cores_a_worker(min(workers, len(calls)))

    def ready() -> int | None:
        for i, k in enumerate(pending):
            if all(j in done for j in needs[k]):
                return pending.pop(i)
        return None

    def give(w: _Worker) -> None:
        w.call = ready()
        if w.call is None and pending:
            return  # idle until a prerequisite returns
        w.ended = w.call is None
        with contextlib.suppress(OSError):  # a dead worker: its sentinel tells
            w.conn.send(None if w.call is None else (w.call, calls[w.call]))

    def settle(k: int, value: Any, ok: bool) -> None:
        """Call k's result; calls waiting for a failed one fail in turn, unrun."""
        results[k] = value if ok else failed(k, value)
        if ok:
            done.add(k)
            return
        for j in [j for j in pending if k in needs[j]]:
            if j in pending:
                pending.remove(j)
                settle(j, PrerequisiteFailed(f"not run: call {k}, which it waits for, failed"),
                       False)  # fmt: skip

    try:
        with (
            _signal_wakeup() as woken,
            tqdm(total=len(calls), disable=not progress, desc="recordings", unit="rec") as bar,
        ):
            for _ in range(min(workers, len(calls))):
                pool.append(_start(ctx, fn, threads))
                give(pool[-1])
            while len(results) < len(calls):
                busy = [w for w in pool if w.call is not None]
                assert busy, "calls left but none running"  # the first pending one is ready
                got = wait([*woken, *(x for w in busy for x in (w.conn, w.process.sentinel))])
                for sock in woken:  # a signal: its handler runs now, in this thread
                    with contextlib.suppress(BlockingIOError):
                        sock.recv(4096)
                for w in busy:
                    if w.conn not in got and w.process.sentinel not in got:
                        continue
                    reply = _receive(w.conn) if w.conn in got else None
                    if reply is not None:
                        k, ok, value = reply
                        settle(k, value, ok)
                    else:  # it died in its call
                        assert w.call is not None
                        w.process.join()
                        if w.process.exitcode == _INTERRUPTED_EXIT:  # Ctrl-C reached it first
                            raise KeyboardInterrupt("a worker was interrupted")
                        why = _died(w.process.pid, w.process.exitcode)
                        settle(w.call, WorkerDied(why), False)
                    bar.n = len(results)
                    bar.refresh()
                    if reply is None or w.process.sentinel in got:  # another takes over
                        w.process.join()
                        w.conn.close()
                        pool.remove(w)
                        if pending:
                            pool.append(_start(ctx, fn, threads))
                            give(pool[-1])
                    else:
                        give(w)
                for w in pool:  # those waiting: a prerequisite may have returned
                    if w.call is None and not w.ended:
                        give(w)
        for w in pool:  # each is sent None (if not yet): it ends
            if not w.ended:
                with contextlib.suppress(OSError):
                    w.conn.send(None)
            w.process.join()
            w.conn.close()
    except BaseException:
        _stop_all(pool)
        raise
    return [results[k] for k in range(len(calls))]


def _receive(conn: Connection) -> tuple[int, bool, Any] | None:
    """A worker's reply, or None where its end closed (it died)."""
    try:
        reply: tuple[int, bool, Any] = conn.recv()
    except (EOFError, OSError):
        return None
    return reply


def _died(pid: int | None, code: int | None) -> str:
    if code is not None and code < 0:
        name = signal.Signals(-code).name
        why = " (out of memory?)" if -code == signal.SIGKILL else ""
        return f"worker process {pid} was killed by {name}{why}"
    return f"worker process {pid} ended with exit status {code}"
