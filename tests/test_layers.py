"""The package's layers: no import cycles, no layer importing one above it, and light imports.

Layers, lowest first: ``flows`` (bijectors) and ``hugepages``; ``models`` and ``data``; ``runs`` (run
directories and configuration); ``synthesis`` (generation, paths, foot locking, BVH out); ``evaluation`` (which
scores generated motion, along paths too); ``training`` and ``live`` (the live page's server and characters);
``cli``.
"""

import ast
import json
import subprocess
import sys
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = SRC / "moglow_jax"
RANK = {"flows": 0, "hugepages": 0, "models": 1, "data": 1, "runs": 2, "synthesis": 3, "evaluation": 4,
        "training": 5, "live": 5, "cli": 6}


def _module_name(path: Path) -> str:
    parts = path.relative_to(SRC).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """Every moglow_jax module this file imports, at module level or inside functions."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("moglow_jax")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if not mod.startswith("moglow_jax"):
                continue
            for a in node.names:  # "from . import recurrent" names a module
                sub = f"{mod}.{a.name}"
                out.add(sub if (SRC / Path(*sub.split("."))).with_suffix(".py").exists() else mod)
    return out - {name}


def _graph() -> dict[str, set[str]]:
    return {_module_name(p): _imports(p) for p in PACKAGE.rglob("*.py")}


def _layer(module: str) -> str:
    return module.split(".")[1] if "." in module else "moglow_jax"


def test_no_layer_imports_a_layer_above_it():
    bad = []
    for module, deps in _graph().items():
        if module == "moglow_jax":
            continue
        for dep in deps:
            if dep != "moglow_jax" and RANK[_layer(dep)] > RANK[_layer(module)]:
                bad.append(f"{module} -> {dep}")
            if _layer(module) != _layer(dep) and RANK[_layer(dep)] == RANK[_layer(module)] and _layer(module) in (
                    "evaluation", "synthesis"):
                bad.append(f"{module} -> {dep} (siblings)")
    assert not bad, bad


def test_no_import_cycles():
    graph = _graph()
    # A package's __init__ re-exporting its own modules is not a cycle of the modules themselves.
    graph = {m: {d for d in deps if not (m.startswith(d + ".") or d.startswith(m + "."))} for m, deps in graph.items()}
    state, stack, cycles = {}, [], []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for d in graph.get(m, ()):
            if state.get(d) == "open":
                cycles.append(stack[stack.index(d):] + [d])
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = "done"

    for m in sorted(graph):
        if m not in state:
            visit(m)
    assert not cycles, cycles


def test_no_module_is_longer_than_about_400_lines():
    long = {str(p.relative_to(SRC)): n for p in PACKAGE.rglob("*.py") if (n := len(p.read_text().splitlines())) > 420}
    assert not long, long


def test_the_model_and_the_bijectors_import_neither_distrax_nor_flax():
    code = ("import sys, json; import moglow_jax.models.moglow, moglow_jax.models.registry, moglow_jax.flows; "
            "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules} & {'distrax', 'flax', "
            "'tensorflow_probability', 'orbax', 'matplotlib'})))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert json.loads(out) == []
    # ... and the lazy names still resolve, to the real thing.
    code = "from moglow_jax import flows; print(flows.MLP.__module__, flows.as_distribution.__module__)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["moglow_jax.flows.conditioners", "moglow_jax.flows.distrax_interop"]
