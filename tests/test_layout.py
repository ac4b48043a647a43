"""The package reads as the pipeline: no module imports one that stands later in the flow,
and the model package uses the data package's public API alone."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# the flow, earliest first; a module may import its own layer and the ones before it
LAYERS = ["foundation", "recording", "stages", "store", "pipeline"]
FOUNDATION = {"_version", "errors", "types", "config", "geometry", "classes", "atomic"}


def _layer(module: str) -> str | None:
    """The layer of `egonav_data.X...`; None for the package root and synth."""
    parts = module.split(".")
    if parts[0] != "egonav_data" or len(parts) == 1:
        return None
    if parts[1] in FOUNDATION:
        return "foundation"
    return parts[1] if parts[1] in LAYERS else None


def _imports(path: Path, package: str) -> list[tuple[int, str]]:
    """(line, absolute module) of every import in a file of `package` (dotted)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            names = [f"{mod}.{a.name}" for a in node.names]
            out += [(node.lineno, mod)] + [(node.lineno, n) for n in names]
        elif isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
    return out


def _package_of(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    return ".".join(parts[:-1])  # a module's package; an __init__'s is its own folder


def test_no_module_imports_a_later_stage() -> None:
    bad = []
    for path in sorted((ROOT / "egonav_data").rglob("*.py")):
        own = _layer(".".join(path.relative_to(ROOT).with_suffix("").parts))
        if own is None:
            continue
        for line, mod in _imports(path, _package_of(path)):
            other = _layer(mod)
            if other is not None and LAYERS.index(other) > LAYERS.index(own):
                bad.append(f"{path.relative_to(ROOT)}:{line} ({own}) imports {mod} ({other})")
    assert not bad, "\n".join(bad)


def test_the_model_package_uses_only_the_public_api() -> None:
    import egonav_data

    public = set(egonav_data.__all__)
    bad = []
    for path in sorted((ROOT / "egonav_model").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("egonav_data"):
                names = [a.name for a in node.names]
                if node.module != "egonav_data" or not set(names) <= public:
                    bad.append(f"{path.relative_to(ROOT)}:{node.lineno} from {node.module}")
            elif isinstance(node, ast.Import):
                bad += [
                    f"{path.relative_to(ROOT)}:{node.lineno} import {a.name}"
                    for a in node.names
                    if a.name.startswith("egonav_data")
                ]
    assert not bad, "\n".join(bad)


def test_the_checker_sees_a_backward_import(tmp_path: Path) -> None:
    """The rule's own check: a stage importing the store is caught."""
    f = tmp_path / "x.py"
    f.write_text("from ..store import Dataset\nfrom .panorama import Renderer\n")
    mods = [m for _, m in _imports(f, "egonav_data.stages")]
    assert "egonav_data.store" in mods and "egonav_data.stages.panorama" in mods
    assert _layer("egonav_data.store.reads") == "store"
    assert _layer("egonav_data.errors") == "foundation"
