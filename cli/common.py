"""What every command shares: one-line errors and the exit codes of SPEC §7."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from typing import Any, TypeVar

import click

from egonav_data.errors import ConfigError, DatasetError, EgonavDataError
from egonav_model.errors import CheckpointError, EgonavModelError, ShapeError
from egonav_model.errors import ConfigError as ModelConfigError

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
F = TypeVar("F", bound=Callable[..., Any])


def fail(message: str, code: int = EXIT_FAILED) -> None:
    click.echo(f"{click.get_current_context().info_name}: error: {message}", err=True)
    sys.exit(code)


def handle_errors(fn: F) -> F:
    """Library errors become one line on stderr and an exit code, never a traceback."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except (ConfigError, DatasetError, ModelConfigError, CheckpointError, ShapeError) as exc:
            fail(str(exc), EXIT_USAGE)
        except (EgonavDataError, EgonavModelError) as exc:
            fail(str(exc), EXIT_FAILED)
        except KeyboardInterrupt:
            fail(
                "interrupted; re-run the same command to finish (finished work is kept)",
                EXIT_FAILED,
            )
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
