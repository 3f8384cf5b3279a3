"""The package's dependency rules, read from the source with ``ast`` (every import: module level and in functions).

1. No import cycles between egr_ms modules, lazy imports included.
2. No module imports another module's private (underscore) names, nor reads them off an imported module.
3. The maths, the policy, training and the demo reader import no simulator (mani_skill, sapien), not even
   lazily and not through other egr_ms modules (importing a module also runs its packages' ``__init__``).
4. The envs import nothing from the policy, training or evaluation.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import egr_ms

ROOT = Path(egr_ms.__file__).parent
SIMULATOR = ("mani_skill", "sapien")
SIM_FREE = (  # modules, or packages with everything under them
    "egr_ms.choices", "egr_ms.env_options", "egr_ms.evidence", "egr_ms.fileio", "egr_ms.layout", "egr_ms.policy",
    "egr_ms.profiles", "egr_ms.sensors", "egr_ms.train", "egr_ms.demos.trajectory", "egr_ms.demos.dataset",
    "egr_ms.demos.benchmark", "egr_ms.eval.baselines", "egr_ms.eval.results", "egr_ms.analysis",
    "egr_ms.export", "egr_ms.wire",  # the LeRobot export reads demos only; the wire format is msgpack
)
ENV_SIDE_MAY_NOT_IMPORT = ("egr_ms.policy", "egr_ms.train", "egr_ms.eval", "egr_ms.analysis")


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in sorted(ROOT.rglob("*.py"))}


def is_package(mod: str) -> bool:
    return MODULES[mod].name == "__init__.py"


def under(mod: str, prefix: str) -> bool:
    return mod == prefix or mod.startswith(prefix + ".")


def resolve(mod: str, node: ast.ImportFrom) -> str:
    """The absolute module an ImportFrom names (relative imports resolved against ``mod``)."""
    if not node.level:
        return node.module or ""
    base = mod.split(".") if is_package(mod) else mod.split(".")[:-1]
    base = base[: len(base) - node.level + 1]
    return ".".join(base + ([node.module] if node.module else []))


def imports(mod: str) -> list[tuple[str, str | None, int]]:
    """(imported module, imported name or None, line) of every import statement anywhere in ``mod``.
    ``from pkg import sub`` where ``sub`` is a module names the module ``pkg.sub``."""
    out = []
    for node in ast.walk(ast.parse(MODULES[mod].read_text())):
        if isinstance(node, ast.Import):
            out += [(a.name, None, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            target = resolve(mod, node)
            for a in node.names:
                sub = f"{target}.{a.name}"
                out.append((sub, None, node.lineno) if sub in MODULES else (target, a.name, node.lineno))
    return out


def edges(mod: str) -> set[str]:
    """The egr_ms modules ``mod`` imports directly (anywhere in it)."""
    return {m for m, _, _ in imports(mod) if m in MODULES and m != mod}


def loaded_by(mod: str) -> set[str]:
    """What importing ``mod`` itself runs besides it: its parent packages' ``__init__`` modules."""
    parts = mod.split(".")
    return {".".join(parts[:i]) for i in range(1, len(parts))} & set(MODULES)


def test_the_rules_see_every_module_and_its_lazy_imports():
    # the checks below mean something only if the scan finds the package and the imports inside functions
    assert {"egr_ms.policy.model", "egr_ms.train.trainer", "egr_ms.envs.robot", "egr_ms.demos.dataset"} <= set(MODULES)
    assert "egr_ms.demos.dataset" in edges("egr_ms.train.trainer")  # a function-level import
    assert any(m.startswith("mani_skill") for m, _, _ in imports("egr_ms.envs.robot"))


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a path [a, b, ..., a], or None. Depth-first search with colours.

    >>> find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}), find_cycle({"a": {"b"}, "b": set()})
    (['a', 'b', 'c', 'a'], None)
    """
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if m not in state and (found := visit(m)):
                return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (found := visit(n)):
            return found
    return None


def test_find_cycle_finds_a_planted_cycle():
    graph = {m: edges(m) for m in MODULES}
    graph["egr_ms.layout"] = graph["egr_ms.layout"] | {"egr_ms.policy.model"}  # the model imports layout
    assert find_cycle(graph) is not None


def test_no_import_cycles_lazy_imports_included():
    cycle = find_cycle({m: edges(m) for m in MODULES})
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_no_module_uses_another_modules_private_names():
    bad = []
    for mod in MODULES:
        module_aliases = {}  # local name -> egr_ms module it is bound to
        for node in ast.walk(ast.parse(MODULES[mod].read_text())):
            if isinstance(node, ast.ImportFrom):
                target = resolve(mod, node)
                for a in node.names:
                    if f"{target}.{a.name}" in MODULES:
                        module_aliases[a.asname or a.name] = f"{target}.{a.name}"
                    elif under(target, "egr_ms") and a.name.startswith("_") and not a.name.startswith("__"):
                        bad.append(f"{mod}:{node.lineno} imports {target}.{a.name}")
            elif isinstance(node, ast.Import):
                module_aliases.update({a.asname: a.name for a in node.names if a.asname and a.name in MODULES})
        for node in ast.walk(ast.parse(MODULES[mod].read_text())):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                    and node.value.id in module_aliases and node.attr.startswith("_")
                    and not node.attr.startswith("__")):
                bad.append(f"{mod}:{node.lineno} reads {module_aliases[node.value.id]}.{node.attr}")
    assert not bad, "private names used across modules:\n" + "\n".join(bad)


def simulator_path(mod: str) -> list[str] | None:
    """A chain of imports from ``mod`` to mani_skill or sapien, or None (breadth-first: the shortest)."""
    seen, frontier = {mod: [mod]}, [mod]
    while frontier:
        nxt = []
        for m in frontier:
            for target, _, line in imports(m):
                if target.split(".")[0] in SIMULATOR:
                    return seen[m] + [f"{target} (line {line})"]
            for n in (edges(m) | loaded_by(m)) - set(seen):
                seen[n] = seen[m] + [n]
                nxt.append(n)
        frontier = nxt
    return None


@pytest.mark.parametrize("mod", [m for m in MODULES if any(under(m, p) for p in SIM_FREE)])
def test_maths_policy_training_and_demo_reading_import_no_simulator(mod):
    path = simulator_path(mod)
    assert path is None, f"{mod} imports the simulator: " + " -> ".join(path)


def test_the_simulator_check_finds_an_env_module():
    assert simulator_path("egr_ms.envs.robot_urdf") is not None  # through egr_ms/envs/__init__.py


def test_envs_import_nothing_from_policy_train_or_eval():
    bad = [f"{mod}:{line} imports {target}" for mod in MODULES if under(mod, "egr_ms.envs")
           for target, _, line in imports(mod) if any(under(target, p) for p in ENV_SIDE_MAY_NOT_IMPORT)]
    assert not bad, "\n".join(bad)


def test_envs_reach_nothing_of_policy_train_or_eval_through_other_modules():
    for mod in (m for m in MODULES if under(m, "egr_ms.envs")):
        seen, frontier = {mod}, [mod]
        while frontier:
            frontier = [n for m in frontier for n in edges(m) - seen]
            seen |= set(frontier)
        assert not [m for m in seen if any(under(m, p) for p in ENV_SIDE_MAY_NOT_IMPORT)], mod


def test_eval_takes_only_checkpoint_reading_from_train():
    bad = [f"{mod}:{line} imports {target}" for mod in MODULES if under(mod, "egr_ms.eval")
           for target, _, line in imports(mod) if under(target, "egr_ms.train") and target != "egr_ms.train.checkpoint"]
    assert not bad, "\n".join(bad)
