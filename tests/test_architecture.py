"""The package's shape (docs/architecture.md), checked on its source: stages import one way, no
import cycles, no imports hidden in functions, no module importing another's private names."""

import ast
import pathlib

import flexmb

PACKAGE = pathlib.Path(flexmb.__file__).parent
#: the pipeline's stages in import order: a module may import from its own stage and earlier ones
#: (the applications, e.g. ``flexmb.identify``, after the core: they build on the public
#: functions; the front doors last: pictures, files and robots, the command line)
STAGES = ("scene", "model", "perf", "core", "top", "control", "identify", "montecarlo", "plot", "io", "cli")


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
        yield ".".join(parts), path, rel.name == "__init__"


def _resolve(module, is_pkg, node):
    """The absolute module an ``ImportFrom`` names (relative levels resolved)."""
    if node.level == 0:
        return node.module or ""
    base = module.split(".")
    base = base[:len(base) - node.level + (1 if is_pkg else 0)]
    return ".".join(base + ([node.module] if node.module else []))


def _is_module(name):
    p = PACKAGE.parent / pathlib.Path(*name.split("."))
    return p.with_suffix(".py").exists() or (p / "__init__.py").exists()


def _imports():
    """``(module, path, imported module, imported names, inside a function)`` for every import
    of flexmb by flexmb."""
    for module, path, is_pkg in _modules():
        tree = ast.parse(path.read_text())
        funcs = [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]
        nested = {id(n) for f in funcs for n in ast.walk(f) if n is not f}
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                target = _resolve(module, is_pkg, node)
                names = [a.name for a in node.names]
            elif isinstance(node, ast.Import):
                target, names = None, [a.name for a in node.names]
            else:
                continue
            targets = [target] if target else names
            for t in targets:
                if t == "flexmb" or t.startswith("flexmb."):
                    yield module, path, t, names, id(node) in nested


def _stage(module):
    parts = module.split(".")
    return parts[1] if len(parts) > 2 or (len(parts) == 2 and parts[1] in STAGES) else "top"


def test_no_imports_inside_functions():
    """Outside the demo entry point (which sets float64 before importing flexmb)."""
    found = [f"{m}: {t}" for m, p, t, _, inside in _imports() if inside and p.name != "__main__.py"]
    assert not found, found


def test_no_private_names_imported_from_other_modules():
    bad = []
    for m, _, t, names, _ in _imports():
        for n in names:
            if n.startswith("_") and not _is_module(f"{t}.{n}"):
                bad.append(f"{m} imports {t}.{n}")
    assert not bad, bad


def test_stages_import_one_way_and_no_cycles():
    graph, bad = {}, []
    for m, p, t, names, _ in _imports():
        if p.name == "__main__.py" or m == "flexmb.scenes":
            continue
        targets = [f"{t}.{n}" for n in names if _is_module(f"{t}.{n}")] or [t]
        for target in targets:
            graph.setdefault(m, set()).add(target)
            if m != "flexmb" and STAGES.index(_stage(target)) > STAGES.index(_stage(m)):
                bad.append(f"{m} ({_stage(m)}) imports {target} ({_stage(target)})")
    assert not bad, bad
    # a package's __init__ importing its own modules is no cycle; anything else closing a loop is
    state, cycle = {}, []

    def visit(n, path):
        state[n] = 1
        for k in sorted(graph.get(n, ())):
            if state.get(k) == 1:
                cycle.append(path + [k])
            elif k not in state:
                visit(k, path + [k])
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n, [n])
    assert not cycle, cycle
