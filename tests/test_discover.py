"""A folder's search names every file it cannot read as a recording, with the reason.

Files named like recordings (`.bag`, `.mcap`, `.db3`) that are none reach the user: in
`discover_sources`' skipped list, in the ingest report and its summary, and in the CLI's
output and `--report` JSON. Files of other names (notes, pictures) are passed over quietly.
"""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

from click.testing import CliRunner
from egonav_cli.ingest import main

from egonav_data import ingest
from egonav_data.recording import discover_sources


def make_folder(root: Path) -> dict[str, Path]:
    """A trajectory that is fine, and beside it, deeper down, what a folder also holds."""
    (root / "session" / "bag_parts").mkdir(parents=True)
    good = root / "session" / "walk.txt"
    good.write_text(
        "".join(f"{1.0 + i / 30:.6f} {0.03 * i:.4f} 0.0 1.2 0 0 0 1\n" for i in range(90))
    )
    garbage = root / "session" / "broken.bag"
    garbage.write_bytes(b"\x00\x17not a bag at all" * 50)
    empty = root / "session" / "cut.mcap"
    empty.write_bytes(b"")
    db3 = root / "session" / "bag_parts" / "run_0.db3"  # a ROS 2 bag without metadata.yaml
    with sqlite3.connect(db3) as db:
        db.execute("CREATE TABLE messages (id INTEGER PRIMARY KEY, timestamp INTEGER)")
    (root / "session" / "notes.txt").write_text("walked the corridor twice\n")
    (root / "session" / "photo.jpg").write_bytes(b"\xff\xd8\xff\xe0 not really")
    return {"good": good, "garbage": garbage, "empty": empty, "db3": db3}


def test_discover_sources_names_unreadable_files(tmp_path: Path) -> None:
    files = make_folder(tmp_path)
    found, skipped = discover_sources([tmp_path])
    assert found == [files["good"]]
    reasons = dict(skipped)
    assert set(reasons) == {files["garbage"], files["empty"], files["db3"]}
    assert "does not start like" in reasons[files["garbage"]]
    assert "empty" in reasons[files["empty"]]
    assert "metadata.yaml" in reasons[files["db3"]] and "ros2 bag reindex" in reasons[files["db3"]]


def test_ingest_reports_each_unreadable_file_and_keeps_the_rest(tmp_path: Path) -> None:
    files = make_folder(tmp_path / "in")
    report = ingest([tmp_path / "in"], tmp_path / "ds")
    by_source = {r.source: r for r in report.recordings}
    assert by_source[str(files["good"])].status == "done"
    summary = report.summary()
    for key in ("garbage", "empty", "db3"):
        r = by_source[str(files[key])]
        assert r.status == "failed" and r.reason
        assert f"FAILED {files[key]}: {r.reason}" in summary
    assert "notes.txt" not in summary and "photo.jpg" not in summary


def test_cli_prints_and_reports_unreadable_files(tmp_path: Path) -> None:
    files = make_folder(tmp_path / "in")
    out = tmp_path / "report.json"
    result = CliRunner().invoke(
        main, [str(tmp_path / "in"), "-o", str(tmp_path / "ds"), "--report", str(out), "-q"]
    )
    assert result.exit_code == 1, result.output
    for key in ("garbage", "empty", "db3"):
        assert str(files[key]) in result.output
    recs = {r["source"]: r for r in json.loads(out.read_text())["recordings"]}
    assert recs[str(files["good"])]["status"] == "done"
    assert "metadata.yaml" in recs[str(files["db3"])]["reason"]
