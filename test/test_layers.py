"""The package's layering (README, "Layers"), checked on the import statements of every
module: a layer imports only the layers below it. Fails when a module reaches up or across."""
import ast
import pathlib

import pytest

PKG = pathlib.Path(__file__).resolve().parent.parent / "ins_gnss_fusion"

#: what each layer may import of the package (besides itself); the neutral modules
#: solution, stamps and frames sit just above core
ALLOWED = {
    "core": set(),
    "solution": set(),
    "stamps": set(),
    "frames": {"core"},
    "config": {"core"},
    "fusion": {"core", "config", "solution"},
    "analysis": {"core", "solution", "stamps", "frames"},
    "data": {"core", "solution", "stamps", "frames", "config"},
    "pipeline": {"core", "config", "fusion", "solution", "analysis"},
    "ros": {"core", "config", "fusion", "solution", "stamps", "frames", "data", "analysis"},
}


def _layer(path):
    rel = path.relative_to(PKG)
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def _package_imports(path):
    """The top-level package modules ``path`` imports (absolute or relative)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    depth = len(path.relative_to(PKG).parts) - 1
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                parts = a.name.split(".")
                if parts[0] == "ins_gnss_fusion" and len(parts) > 1:
                    out.add(parts[1])
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0:
                parts = (node.module or "").split(".")
                if parts[0] != "ins_gnss_fusion":
                    continue
                names = parts[1:2] or [a.name for a in node.names]
            else:
                up = node.level - 1            # levels above the module's own package
                if up > depth:
                    continue
                base = list(path.relative_to(PKG).parts[:depth - up])
                parts = base + (node.module.split(".") if node.module else [])
                names = parts[:1] or [a.name for a in node.names]
            out.update(names)
    return out


MODULES = sorted(p for p in PKG.rglob("*.py") if _layer(p) in ALLOWED)


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PKG)))
def test_a_layer_imports_only_the_layers_below_it(path):
    layer = _layer(path)
    bad = sorted(m for m in _package_imports(path) - {layer}
                 if m not in ALLOWED[layer] and not m.startswith("__"))
    assert not bad, f"{path.relative_to(PKG)} ({layer}) imports {bad}"


def test_the_check_sees_a_wrong_import(tmp_path):
    # the checker itself: a core module that imports config is caught
    fake = PKG / "core" / "_layer_probe.py"
    fake.write_text("from .. import config\nfrom ..data import turin\n", encoding="utf-8")
    try:
        assert _package_imports(fake) == {"config", "data"}
    finally:
        fake.unlink()


def test_only_ros_imports_rclpy_or_messages():
    for path in MODULES:
        if _layer(path) == "ros":
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            for name in names:
                top = name.split(".")[0]
                assert top != "rclpy" and not top.endswith("_msgs"), (path, name)
