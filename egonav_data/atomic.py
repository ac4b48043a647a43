"""Files written whole or not at all: under a hidden temporary name in their final folder,
then renamed into place, so that a reader (ours, pyarrow, DuckDB, ...) never sees half a file
(Parquet readers skip names that start with a dot)."""

from __future__ import annotations

import contextlib
import json
import os
import socket
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

TMP_PREFIX = ".tmp-"


def temporary_path(target: Path) -> Path:
    tag = f"{socket.gethostname()}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    return target.parent / f"{TMP_PREFIX}{target.name}.{tag}"


@contextlib.contextmanager
def atomic_path(target: Path) -> Iterator[Path]:
    """A temporary path to write; renamed onto `target` on success, removed on failure."""
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_path(target)
    try:
        yield tmp
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def write_json_atomic(target: Path, data: Any) -> None:
    with atomic_path(target) as tmp:
        tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")


def remove_stale_temporaries(folder: Path, name: str = "") -> int:
    """Delete temporaries of `name` (all if empty) left in `folder` by killed runs; how many."""
    n = 0
    if not folder.is_dir():
        return 0
    for p in folder.iterdir():
        if p.name.startswith(TMP_PREFIX + name):
            with contextlib.suppress(FileNotFoundError):
                p.unlink()
                n += 1
    return n
