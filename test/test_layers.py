"""The package's layering (README, "Layers"), checked on the import statements of every
module: a layer imports only the layers below it, and no module imports itself back through
others (no import circle). Fails when a module reaches up or across."""
import ast
import pathlib

import pytest

PKG = pathlib.Path(__file__).resolve().parent.parent / "ins_gnss_fusion"

#: what each layer may import of the package (besides itself), lowest first; the neutral
#: modules solution, stamps, health, transforms, param_yaml (numpy only) and frames sit just
#: above core
ALLOWED = {
    "core": set(),
    "solution": set(),
    "transforms": set(),
    "stamps": set(),
    "health": set(),
    "param_yaml": set(),
    "frames": {"core"},
    "config": {"core", "param_yaml"},
    "fusion_run": {"core"},
    "fusion": {"core", "config", "solution", "health", "fusion_run"},
    "analysis": {"core", "solution", "stamps", "frames"},
    "data": {"core", "solution", "stamps", "frames", "config"},
    "profiles": {"core", "config", "data", "frames"},
    "ros": {"core", "config", "fusion", "solution", "stamps", "frames", "data", "analysis",
            "health", "transforms", "fusion_run"},
    "app": {"core", "config", "fusion", "solution", "stamps", "frames", "data", "analysis",
            "profiles", "ros", "health", "transforms", "fusion_run"},
    "cli": {"core", "config", "fusion", "solution", "stamps", "frames", "data", "analysis",
            "profiles", "ros", "app", "health", "transforms", "fusion_run"},
}


def _layer(path):
    rel = path.relative_to(PKG)
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def _module(path):
    """``path``'s dotted name inside the package (``app.offline``, ``core``, ``cli``)."""
    parts = list(path.relative_to(PKG).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imported(path):
    """The package modules ``path`` imports (dotted names inside the package, as written:
    ``from ..core import earth`` gives ``core`` and ``core.earth``)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = list(path.relative_to(PKG).parts[:-1])
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                parts = a.name.split(".")
                if parts[0] == "ins_gnss_fusion" and len(parts) > 1:
                    out.add(".".join(parts[1:]))
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0:
                parts = (node.module or "").split(".")
                if parts[0] != "ins_gnss_fusion":
                    continue
                base = parts[1:]
            else:
                up = node.level - 1
                if up > len(package):
                    continue
                base = package[:len(package) - up] + (node.module.split(".")
                                                       if node.module else [])
            if base:
                out.add(".".join(base))
            out.update(".".join(base + [a.name]) for a in node.names)
    return out


def _package_imports(path):
    """The top-level package modules ``path`` imports."""
    return {name.split(".")[0] for name in _imported(path)}


MODULES = sorted(p for p in PKG.rglob("*.py") if _layer(p) in ALLOWED)


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PKG)))
def test_a_layer_imports_only_the_layers_below_it(path):
    layer = _layer(path)
    bad = sorted(m for m in _package_imports(path) - {layer}
                 if m not in ALLOWED[layer] and not m.startswith("__"))
    assert not bad, f"{path.relative_to(PKG)} ({layer}) imports {bad}"


def test_every_module_is_in_a_layer():
    loose = sorted(str(p.relative_to(PKG)) for p in PKG.rglob("*.py")
                   if _layer(p) not in ALLOWED and p.name != "__init__.py")
    assert not loose, f"modules outside every layer: {loose}"


def _graph():
    names = {_module(p): p for p in MODULES}
    return {m: {i for i in _imported(p) if i in names and i != m} for m, p in names.items()}


def _cycles(graph):
    """The import circles of ``graph`` (module -> the modules it imports), each once."""
    found, state = [], {}

    def visit(node, trail):
        state[node] = "open"
        for nxt in sorted(graph[node]):
            if state.get(nxt) == "open":
                found.append(trail[trail.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt, trail + [nxt])
        state[node] = "done"

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    return found


def test_no_module_imports_itself_back_through_others():
    graph = _graph()
    # a package's __init__ that only documents it imports nothing; a module importing its
    # own package's other modules is fine as long as none leads back
    assert not _cycles(graph), _cycles(graph)


def test_the_circle_check_sees_a_circle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == [["a", "b", "c", "a"]]
    assert not _cycles({"a": {"b"}, "b": set()})


def test_the_check_sees_a_wrong_import(tmp_path):
    # the checker itself: a core module that imports config is caught
    fake = PKG / "core" / "_layer_probe.py"
    fake.write_text("from .. import config\nfrom ..data import turin\n", encoding="utf-8")
    try:
        assert _package_imports(fake) == {"config", "data"}
        assert {"config", "data.turin"} <= _imported(fake)
    finally:
        fake.unlink()


def test_layer_facts():
    """The figures the README states: no circle, no import up, the largest module."""
    sizes = {str(p.relative_to(PKG)): len(p.read_text(encoding="utf-8").splitlines())
             for p in MODULES}
    largest = max(sizes, key=sizes.get)
    print(f"\n{len(MODULES)} modules in {len(ALLOWED)} layers, no circle; the largest: "
          f"{largest}, {sizes[largest]} lines")
    assert sizes[largest] < 700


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


#: what a node process has no use for, and what each would add to its every start (s over
#: numpy's 0.24, measured here): scipy.signal 1.1, scipy.optimize 0.5, matplotlib.pyplot 0.8,
#: dask.distributed 0.7, optuna 0.2, numba 0.6 (the offline run's kernels)
NOT_AT_NODE_START = ("scipy.signal", "scipy.stats", "scipy.optimize", "matplotlib", "dask",
                     "optuna", "numba")


@pytest.mark.parametrize("node", ["fusion_node", "outage_injector", "bag_player",
                                  "bag_recorder", "wheel_input", "map_odom"])
def test_a_node_starts_without_the_offline_tools(node):
    """Every graph replay starts four node processes: what they import costs every run."""
    import subprocess
    import sys
    code = (f"import sys, ins_gnss_fusion.ros.{node}; "
            f"print(','.join(m for m in {NOT_AT_NODE_START!r} if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120, check=True)
    assert r.stdout.strip() == "", (node, r.stdout)
