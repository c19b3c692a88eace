"""Dependencies point one way: the CLI on top, then the commands, the trainers, the Lightning
modules, then models / diffusion / losses / metrics (and the shared run machinery), then data
and body at the bottom. Every import in mospa/ counts, module-level or inside a function."""

from __future__ import annotations

import ast
from pathlib import Path

import mospa

PACKAGE = Path(mospa.__file__).resolve().parent

# Rooms and their tier: an import from one room to another must go to the same tier or a lower
# one, and no rooms may import each other in a circle. mospa.training holds two rooms: MOSPA's
# LightningModule (below the baselines, whose modules extend it) and the trainer (above every
# module it builds). mospa.synth (the built-in dataset) and mospa.config (whose schema names the
# data's feature parts and genres) are part of the data room.
TIERS = {
    "mospa": 0, "mospa.utils": 0, "mospa.body": 0,
    "mospa.data": 1,
    "mospa.models": 2, "mospa.diffusion": 2, "mospa.losses": 2, "mospa.metrics": 2, "mospa.optim": 2,
    "mospa.media": 2, "mospa.viz": 2, "mospa.runs": 2,
    "mospa.training": 3, "mospa.training.module": 3, "mospa.evaluator": 3,
    "mospa.baselines": 4,
    "mospa.registry": 5,
    "mospa.training.run": 6,
    "mospa.sampling": 7, "mospa.evaluation": 7, "mospa.behaviour": 7, "mospa.sweeps": 7, "mospa.demo": 7,
    "mospa.world": 7, "mospa.live": 7, "mospa.heard": 7,
    "mospa.report": 7,
    "mospa.cli": 8,
}
MERGED = {"mospa.synth": "mospa.data", "mospa.config": "mospa.data"}


def room(module: str) -> str:
    parts = module.split(".")
    if parts[:2] == ["mospa", "training"] and len(parts) > 2:
        return ".".join(parts[:3])
    name = ".".join(parts[:2])
    return MERGED.get(name, name)


def module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports_of(path: Path) -> set[str]:
    """Every mospa module ``path`` imports (``from a import b`` counts as ``a.b`` when that is one)."""
    mod = module_name(path)
    is_pkg = path.name == "__init__.py"
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = mod.split(".")[: len(mod.split(".")) - node.level + (1 if is_pkg else 0)]
                base = ".".join(anchor + ([base] if base else []))
            for a in node.names:
                sub = f"{base}.{a.name}"
                known = (PACKAGE.parent / Path(*sub.split("."))).with_suffix(".py").is_file()
                out.add(sub if known else base)
    return {m for m in out if m == "mospa" or m.startswith("mospa.")}


def room_graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        src = room(module_name(path))
        for dst in map(room, imports_of(path)):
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
    old = {"mospa.training.module": {"mospa.baselines", "mospa.evaluator"},
           "mospa.baselines": {"mospa.training.module"},
           "mospa.evaluator": {"mospa.training.module", "mospa.training.run"}}
    found = violations(old)
    assert "mospa.training.module -> mospa.baselines (tier 3 imports tier 4)" in found
    assert "mospa.evaluator -> mospa.training.run (tier 3 imports tier 6)" in found
    assert any(v.startswith("circle: ") and "mospa.evaluator" in v for v in found)


def test_trainers_share_the_public_run_machinery():
    """Neither trainer imports the other's private names; both take the run folder, loggers and
    trainer arguments from mospa.runs."""
    for rel in ("training/run.py", "evaluator/train.py"):
        tree = ast.parse((PACKAGE / rel).read_text())
        froms = [n for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and (n.module or "").startswith("mospa")]
        private = [f"{n.module}.{a.name}" for n in froms for a in n.names if a.name.startswith("_")]
        assert private == [], (rel, private)
        names = {a.name for n in froms if n.module == "mospa.runs" for a in n.names}
        assert {"claim_run_dir", "build_loggers", "trainer_kwargs", "finish_wandb", "resolve_run_dir"} <= names, rel
