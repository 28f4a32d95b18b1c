"""The package's import graph: layers point one way, no circles, and ``import descpp`` stays light.

Read statically from the sources (every ``import`` counts, inside functions too), so a lazy import
that closes a circle or reaches upwards fails here as well.
"""
import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "src" / "descpp"

# Lower numbers sit lower; a module may import its own layer or any below it. Every package's
# ``cli`` module (and the ``descpp.cli`` package) is a command layer on top of everything.
LAYERS = [
    {"descpp.version", "descpp.config", "descpp.binary", "descpp.zorder", "descpp.preset_map",
     "descpp.hub", "descpp.output", "descpp.render", "descpp.matching", "descpp.heap"},
    {"descpp.ops"},
    {"descpp.model"},
    {"descpp.weights", "descpp.autotune", "descpp.inputs", "descpp.roll_ensemble"},
    {"descpp.api", "descpp.export"},
    {"descpp"},
    {"descpp.features"},
    {"descpp.data"},
    {"descpp.methods"},
    {"descpp.eval"},
    {"descpp.slam"},
    {"descpp.train"},
    {"descpp.bench"},
    {"descpp.cli"},
]


def module_names() -> dict[str, Path]:
    names = {}
    for path in ROOT.rglob("*.py"):
        parts = path.relative_to(ROOT.parent).with_suffix("").parts
        names[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return names


def import_graph() -> dict[str, set[str]]:
    """module -> the descpp modules it imports (a package's ``__init__`` counts as the package)."""
    names = module_names()
    graph = {}
    for name, path in names.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        targets = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - node.level + 1]
                    module = ".".join(base + ([node.module] if node.module else []))
                else:
                    module = node.module or ""
                for alias in node.names:
                    sub = f"{module}.{alias.name}"
                    targets.add(sub if sub in names else module)
            elif isinstance(node, ast.Import):
                targets.update(a.name for a in node.names)
        graph[name] = {t for t in targets if t in names and t != name}
    return graph


def layer_of(module: str) -> int:
    if module == "descpp.cli" or module.startswith("descpp.cli.") or module.endswith(".cli"):
        return len(LAYERS) - 1
    best = None
    for i, layer in enumerate(LAYERS):
        for prefix in layer:
            if module == prefix or module.startswith(prefix + "."):
                if best is None or len(prefix) > len(best[1]):
                    best = (i, prefix)
    if best is None:
        raise AssertionError(f"{module} is in no layer: add it to LAYERS in {__file__}")
    return best[0]


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_circles():
    assert cycles(import_graph()) == []


def test_the_cycle_finder_finds_one():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_upward_imports():
    upward = [f"{a} -> {b}" for a, targets in sorted(import_graph().items()) for b in sorted(targets)
              if layer_of(b) > layer_of(a)]
    assert upward == []


def test_command_line_code_lives_in_cli_modules():
    """Only command modules build argparse parsers."""
    offenders = []
    for name, path in module_names().items():
        if layer_of(name) == len(LAYERS) - 1:
            continue
        text = path.read_text()
        if "add_parser(" in text or "import argparse" in text:
            offenders.append(name)
    assert offenders == []


def test_import_descpp_stays_light():
    heavy = ["cv2", "matplotlib", "scipy", "skimage", "onnx", "onnxruntime", "yaml"]
    code = f"import sys, descpp; print(' '.join(m for m in {heavy!r} if m in sys.modules))"
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert loaded.split() == []
