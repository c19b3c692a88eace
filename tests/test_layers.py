"""Dependencies point one way, wing by wing: the CLI on top, then the commands (generation,
evaluation, sweeps, the report, the demo), the trainer, the LightningModules, then models /
diffusion / losses / metrics / media (and the shared run machinery), then data and body at the
bottom. Every import in mospa/ counts, module-level or inside a function."""

from __future__ import annotations

import ast
from pathlib import Path

import mospa

PACKAGE = Path(mospa.__file__).resolve().parent

# The wings in order, bottom first, and their rooms (a room is a wing, or a part of one where
# the wing spans tiers). An import from one room to another must go to the same tier or a
# lower one, and no rooms may import each other in a circle. mospa.training holds several
# rooms: the losses and optimisers (beside the models), MOSPA's LightningModule (below the
# baselines, whose modules extend it), the registry of modules, and the trainer (above every
# module it builds). mospa.evaluation: its metrics sit beside the models (the LightningModules
# log them), its evaluator beside the LightningModules, its protocol and reaction summaries
# with the commands. mospa.synth (the built-in dataset) and mospa.config (whose schema names
# the data's feature parts and genres) are part of the data room.
WINGS = [
    ("mospa", "mospa.utils", "mospa.body"),
    ("mospa.data",),
    ("mospa.models", "mospa.diffusion", "mospa.training", "mospa.training.losses", "mospa.training.optim",
     "mospa.evaluation.metrics", "mospa.media", "mospa.runs"),
    ("mospa.training.module", "mospa.evaluation.evaluator"),
    ("mospa.baselines",),
    ("mospa.training.registry",),
    ("mospa.training.run",),
    ("mospa.generation", "mospa.evaluation", "mospa.sweeps", "mospa.media.report", "mospa.demo"),
    ("mospa.cli",),
]
TIERS = {name: tier for tier, rooms in enumerate(WINGS) for name in rooms}
MERGED = {"mospa.synth": "mospa.data", "mospa.config": "mospa.data"}


def room(module: str) -> str:
    """The most specific room in TIERS that holds ``module`` (``mospa`` itself only for the
    package's own __init__; an unknown wing is its own room, which has no tier)."""
    parts = module.split(".")
    wing = MERGED.get(".".join(parts[:2]), ".".join(parts[:2]))
    for n in range(len(parts), 1, -1):
        if ".".join(parts[:n]) in TIERS:
            return ".".join(parts[:n])
    return wing


def module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports_of(path: Path, source: str | None = None) -> set[str]:
    """Every mospa module ``path`` imports (``from a import b`` counts as ``a.b`` when that is
    one), read from ``source`` if given, else from the file."""
    mod = module_name(path)
    is_pkg = path.name == "__init__.py"
    out: set[str] = set()
    text = path.read_text() if source is None else source
    for node in ast.walk(ast.parse(text, str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = mod.split(".")[: len(mod.split(".")) - node.level + (1 if is_pkg else 0)]
                base = ".".join(anchor + ([base] if base else []))
            for a in node.names:
                sub = f"{base}.{a.name}"
                where = PACKAGE.parent / Path(*sub.split("."))
                known = where.with_suffix(".py").is_file() or (where / "__init__.py").is_file()
                out.add(sub if known else base)
    return {m for m in out if m == "mospa" or m.startswith("mospa.")}


def room_graph(sources: dict[Path, str] | None = None) -> dict[str, set[str]]:
    """Room -> the rooms it imports, over every file of mospa/ (``sources`` stands in for the
    text of some of them)."""
    graph: dict[str, set[str]] = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        src = room(module_name(path))
        for dst in map(room, imports_of(path, (sources or {}).get(path))):
            if dst != src:
                graph.setdefault(src, set()).add(dst)
    return graph


def violations(graph: dict[str, set[str]]) -> list[str]:
    """Upward imports, unknown rooms, and circles among rooms."""
    bad = [f"{a} -> {b} (tier {TIERS.get(a)} imports tier {TIERS.get(b)})"
           for a, outs in sorted(graph.items()) for b in sorted(outs)
           if a not in TIERS or b not in TIERS or TIERS[b] > TIERS[a]]
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                bad.append("circle: " + " -> ".join(stack[stack.index(m):] + [m]))
            elif m not in state:
                visit(m)
        stack.pop()
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n)
    return bad


def test_every_room_has_a_tier():
    rooms = {room(module_name(p)) for p in PACKAGE.rglob("*.py")}
    assert rooms - set(TIERS) == set(), "give the new room a tier in TIERS"


def test_dependencies_point_one_way():
    assert violations(room_graph()) == []


def test_the_check_sees_upward_imports_and_circles():
    # What mospa had before: training's module built the baselines, which extend it; the
    # evaluator borrowed the training module's hooks while training loaded the evaluator.
    old = {"mospa.training.module": {"mospa.baselines", "mospa.evaluation.evaluator"},
           "mospa.baselines": {"mospa.training.module"},
           "mospa.evaluation.evaluator": {"mospa.training.module", "mospa.training.run"}}
    found = violations(old)
    assert "mospa.training.module -> mospa.baselines (tier 3 imports tier 4)" in found
    assert "mospa.evaluation.evaluator -> mospa.training.run (tier 3 imports tier 6)" in found
    assert any(v.startswith("circle: ") and "mospa.evaluation.evaluator" in v for v in found)


def test_trainers_share_the_public_run_machinery():
    """Neither trainer imports the other's private names; both take the run folder, loggers and
    trainer arguments from mospa.runs."""
    for rel in ("training/run.py", "evaluation/evaluator/train.py"):
        tree = ast.parse((PACKAGE / rel).read_text())
        froms = [n for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and (n.module or "").startswith("mospa")]
        private = [f"{n.module}.{a.name}" for n in froms for a in n.names if a.name.startswith("_")]
        assert private == [], (rel, private)
        used = {n.attr for n in ast.walk(tree)
                if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name) and n.value.id == "runs"}
        assert any(n.module == "mospa" and [a.name for a in n.names] == ["runs"] for n in froms), rel
        assert {"claim_run_dir", "build_loggers", "trainer_kwargs", "finish_wandb", "resolve_run_dir"} <= used, rel


def test_an_upward_import_added_inside_a_function_is_refused():
    """The check on the real tree, with one file changed: the data wing's mirror module gets a
    function that imports the sampling command (the generation wing, far above)."""
    path = PACKAGE / "data" / "mirror.py"
    bad = path.read_text() + (
        "\n\ndef _peek(ckpt):\n"
        "    from mospa.generation.sample import load_checkpoint  # lazy: (a deliberate upward import)\n"
        "    return load_checkpoint(ckpt)\n")
    found = violations(room_graph({path: bad}))
    assert found and all("mospa.data -> mospa.generation" in v or v.startswith("circle: ") for v in found), found
    assert any(v.startswith("mospa.data -> mospa.generation (tier 1 imports tier 7)") for v in found)
    assert violations(room_graph({path: path.read_text()})) == []


def lazy_imports_without_reason(text: str, name: str = "<file>") -> list[int]:
    """Line numbers of imports inside a function (or method) whose first line does not say why
    with a ``# lazy: <reason>`` comment."""
    lines = text.splitlines()
    out = []
    for fn in ast.walk(ast.parse(text, name)):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for node in ast.walk(fn):
            if isinstance(node, (ast.Import, ast.ImportFrom)) and "# lazy:" not in lines[node.lineno - 1]:
                out.append(node.lineno)
    return sorted(set(out))


def test_imports_inside_functions_say_why():
    """An import inside a function is there for a reason a reader can see: an optional or slow
    dependency (torch kept out of ``mospa --help``, matplotlib, wandb, viser, the KEMAR slab), a
    worker process, or a module that would otherwise import its importer. Each says which in a
    ``# lazy:`` comment; everything else is imported at the top of its module."""
    missing = {str(p.relative_to(PACKAGE)): lines for p in sorted(PACKAGE.rglob("*.py"))
               if (lines := lazy_imports_without_reason(p.read_text(), str(p)))}
    assert missing == {}


def test_the_lazy_import_check_sees_a_silent_one():
    text = ("import os\n\n\ndef f():\n    import json\n    from math import pi  # lazy: why\n"
            "    return json, pi, os\n")
    assert lazy_imports_without_reason(text) == [5]
