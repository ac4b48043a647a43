"""Reader plumbing: the file that hashes itself as it is read."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from egonav_data import ingest
from egonav_data.recording.base import HashingFile


@pytest.mark.parametrize("threaded", [True, False])
def test_hashing_file_digest_whatever_was_read(tmp_path: Path, threaded: bool) -> None:
    data = np.random.default_rng(0).integers(0, 256, 3_000_000, dtype=np.uint8).tobytes()
    path = tmp_path / "f.bin"
    path.write_bytes(data)
    want = hashlib.sha256(data).hexdigest()
    patterns = [
        [
            ("read", 1000),
            ("read", 500_000),
            ("seek", 2_900_000),
            ("read", 50),
            ("seek", 10),
            ("read", 2_000),
            ("seek", 501_000),
            ("read", 1_000_000),
        ],  # in order, jumps, overlap
        [("seek", 100), ("read", 10)],  # nothing hashed in order
        [("read", 5_000_000)],  # all at once
    ]
    for ops in patterns:
        f = HashingFile(path, threaded)
        for op, n in ops:
            if op == "read":
                f.read(n)
            else:
                f.seek(n)
        pos = f.tell()
        assert f.hexdigest() == want
        assert f.tell() == pos  # the reader's position is kept
        f.close()


def test_marker_holds_the_sources_sha256(tiny_recordings: dict[str, Path], tmp_path: Path) -> None:
    ingest([tiny_recordings["mcap"], tiny_recordings["ros1-bag"]], tmp_path / "ds")
    for src, rid in (
        (tiny_recordings["mcap"], "walk.mcap"),
        (tiny_recordings["ros1-bag"], "walk.bag"),
    ):
        marker = json.loads((tmp_path / "ds/meta/recordings" / f"{rid}.json").read_text())
        assert marker["source_sha256"] == hashlib.sha256(src.read_bytes()).hexdigest()
