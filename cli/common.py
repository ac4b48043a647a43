"""What every command shares: one-line errors, the exit codes (0 done, 1 a failed job, 2 a bad
invocation, 130 interrupted; docs/ingest.md), and how a command stops on Ctrl-C or SIGTERM."""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import signal
import sys
import threading
import typing
from collections.abc import Callable, Iterator
from types import FrameType
from typing import Any, TypeVar

import click

from egonav_data.errors import ConfigError, DatasetError, EgonavDataError

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
EXIT_INTERRUPTED = 130
"""128 + SIGINT, what a shell reports for Ctrl-C; also after SIGTERM (Slurm's stop)."""
RESUME_HINT = "interrupted; re-run the same command to finish (finished work is kept)"
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
F = TypeVar("F", bound=Callable[..., Any])


def fail(message: str, code: int = EXIT_FAILED) -> None:
    click.echo(f"{click.get_current_context().info_name}: error: {message}", err=True)
    sys.exit(code)


class _Interrupted(KeyboardInterrupt):
    """What a stop signal raises in a command."""


@contextlib.contextmanager
def stop_on_signals() -> Iterator[None]:
    """While a command runs, SIGINT (Ctrl-C) and SIGTERM (a scheduler's stop, `kill`) raise
    KeyboardInterrupt, once: the command unwinds (atomic writes remove their temporaries,
    worker processes are stopped) and later signals cannot cut that short. One that Python
    swallowed on its way (raised in a finalizer) is raised again a moment later. Outside the
    main thread (where no handler can be installed) it changes nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    taken: list[int] = []
    main = threading.get_ident()

    def interrupt(signum: int, frame: FrameType | None) -> None:
        if not taken:
            taken.append(signum)
            raise _Interrupted(signal.Signals(signum).name)

    unraisable = sys.unraisablehook

    def rearm(u: Any) -> None:
        if not isinstance(u.exc_value, _Interrupted):
            unraisable(u)
            return
        signum = taken.pop() if taken else signal.SIGINT
        threading.Timer(0.01, signal.pthread_kill, (main, signum)).start()

    previous = {s: signal.signal(s, interrupt) for s in STOP_SIGNALS}
    sys.unraisablehook = rearm
    try:
        yield
    finally:
        sys.unraisablehook = unraisable
        for s, handler in previous.items():
            signal.signal(s, handler)


def _usage_errors() -> tuple[type[BaseException], ...]:
    """Errors of a bad invocation (exit 2). The model package's count only where it was
    imported (it brings torch: a data command neither loads it nor pays its exit)."""
    model = sys.modules.get("egonav_model.errors")
    if model is None:
        return (ConfigError, DatasetError)
    return (ConfigError, DatasetError, model.ConfigError, model.CheckpointError, model.ShapeError)


def _job_errors() -> tuple[type[BaseException], ...]:
    """Errors of a failed job (exit 1)."""
    model = sys.modules.get("egonav_model.errors")
    return (EgonavDataError,) if model is None else (EgonavDataError, model.EgonavModelError)


def handle_errors(fn: F) -> F:
    """Library errors become one line on stderr and an exit code, never a traceback; an
    interrupt (Ctrl-C, SIGTERM) becomes the resume hint and exit 130."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            with stop_on_signals():
                return fn(*args, **kwargs)
        except _usage_errors() as exc:
            fail(str(exc), EXIT_USAGE)
        except _job_errors() as exc:
            fail(str(exc), EXIT_FAILED)
        except KeyboardInterrupt:
            fail(RESUME_HINT, EXIT_INTERRUPTED)
        return None

    return wrapper  # type: ignore[return-value]


def parse_topics(values: tuple[str, ...]) -> dict[str, str]:
    """`ROLE=TOPIC` pairs to a dict; a bad pair is a usage error."""
    from egonav_data.config import ROLES

    out: dict[str, str] = {}
    for v in values:
        role, sep, topic = v.partition("=")
        if not sep or not role or not topic:
            raise click.BadParameter(
                f"{v!r} is not ROLE=TOPIC (e.g. pose=/t265/odom/sample)", param_hint="--topic"
            )
        if role not in ROLES:
            raise click.BadParameter(
                f"unknown role {role!r}; roles are {', '.join(ROLES)}", param_hint="--topic"
            )
        out[role] = topic
    return out


def parse_resolution(value: str) -> tuple[int, int]:
    w, sep, h = value.lower().partition("x")
    if not sep or not w.isdigit() or not h.isdigit():
        raise click.BadParameter(
            f"{value!r} is not WIDTHxHEIGHT, e.g. 848x480", param_hint="--resolution"
        )
    return int(w), int(h)


_TRUE = ("true", "yes", "on", "1")
_FALSE = ("false", "no", "off", "0")


def _parse_value(raw: str, kind: Any) -> Any:
    """`raw` as a value of the annotated type `kind`; ValueError (naming the type) otherwise."""
    args = typing.get_args(kind)
    if type(None) in args:  # X | None: `none` (or nothing) for None
        if raw.strip().lower() in ("", "none", "null"):
            return None
        rest = [a for a in args if a is not type(None)]
        return _parse_value(raw, rest[0])
    origin = typing.get_origin(kind) or kind
    text = raw.strip()
    if kind is bool:
        if text.lower() in _TRUE:
            return True
        if text.lower() in _FALSE:
            return False
        raise ValueError("true or false")
    if kind is int:
        try:
            return int(text)
        except ValueError:
            raise ValueError("an integer") from None
    if kind is float:
        try:
            return float(text)
        except ValueError:
            raise ValueError("a number") from None
    if kind is str:
        return raw
    if origin is tuple:
        try:
            return tuple(float(v) for v in text.replace(" ", "").split(","))
        except ValueError:
            raise ValueError("comma-separated numbers, e.g. 1,2,3") from None
    raise ValueError(f"a {kind}, which --set cannot give")


def parse_settings(
    values: tuple[str, ...], cls: type[Any], flags: dict[str, str]
) -> dict[str, Any]:
    """`KEY=VALUE` pairs (`--set`) to a dict of a dataclass's fields, each value parsed to its
    field's type: bool (true/false, yes/no, on/off, 1/0), int, float, str, a tuple as
    comma-separated numbers, `none` for an optional field. `flags` names the fields that have
    an option of their own (`--topic` for topics): --set refuses those that only it can give.
    A bad pair fails the command with exit 2 and one line."""
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    out: dict[str, Any] = {}
    for v in values:
        key, sep, raw = v.partition("=")
        key = key.strip()
        if not sep or not key:
            fail(f"--set {v!r} is not KEY=VALUE (e.g. --set max_gap_s=0.5)", EXIT_USAGE)
        if key not in hints or key not in names:
            fail(
                f"--set {v!r}: unknown key {key!r}; valid keys are {', '.join(names)}",
                EXIT_USAGE,
            )
        if key in flags:
            fail(f"--set {v!r}: give {key} with {flags[key]} instead", EXIT_USAGE)
        try:
            out[key] = _parse_value(raw, hints[key])
        except ValueError as exc:
            fail(f"--set {v!r}: {key} must be {exc}, got {raw!r}", EXIT_USAGE)
    return out
