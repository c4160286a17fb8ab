"""The service's module structure, checked on the source (AST, nothing imported).

* no module imports another module's underscore names (``from m import _x`` or ``m._x``);
* nothing outside ``service/routes/`` and the app factory imports a route module;
* no import cycles among the service modules, nor among graspcore's (imports under
  ``if TYPE_CHECKING:`` excluded; imports inside functions included: a lazy import is still a
  dependency);
* nothing under ``service/jobs/``, ``service/catalog/`` and ``service/storage/`` imports the web
  framework, and the Celery worker's modules reach none transitively.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SERVICE = ROOT / "service"
GRASPCORE = ROOT / "graspcore"
WEB = ("fastapi", "starlette")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES = {_module_name(p): p for p in sorted(SERVICE.rglob("*.py"))}
CORE_MODULES = {_module_name(p): p for p in sorted(GRASPCORE.rglob("*.py"))}


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(tree: ast.AST) -> list[ast.Import | ast.ImportFrom]:
    """Every import statement, except those under ``if TYPE_CHECKING:``."""
    found: list[ast.Import | ast.ImportFrom] = []

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import | ast.ImportFrom):
            found.append(node)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return found


class Source:
    """One module of a package (``service`` unless told): the package's modules it imports, the
    names it takes, its module aliases."""

    def __init__(self, name: str, path: Path, modules: dict[str, Path] = MODULES,
                 top: str = "service") -> None:
        self.modules, self.top = modules, top
        self.name, self.path = name, path
        self.tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        self.deps: set[str] = set()  # modules of the package
        self.external: set[str] = set()  # top-level packages outside it
        self.taken: list[tuple[str, str]] = []  # (module, name) of `from module import name`
        self.aliases: dict[str, str] = {}  # local name -> service module
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in _imports(self.tree):
            if isinstance(node, ast.Import):
                for a in node.names:
                    self._add(a.name)
                    if a.name in modules:
                        self.aliases[a.asname or a.name.split(".")[0]] = a.name
                continue
            base = node.module or ""
            if node.level:  # relative import
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, *([base] if base else [])])
            for a in node.names:
                sub = f"{base}.{a.name}"
                if sub in modules:  # `from service.jobs import store`
                    self._add(sub)
                    self.aliases[a.asname or a.name] = sub
                else:
                    self._add(base)
                    self.taken.append((base, a.name))

    def _add(self, module: str) -> None:
        top, modules = self.top, self.modules
        if module == top or module.startswith(f"{top}."):
            while module not in modules and "." in module:
                module = module.rpartition(".")[0]
            if module in modules and module != self.name and module != top:
                self.deps.add(module)
        else:
            self.external.add(module.split(".")[0])

    def private_uses(self) -> list[str]:
        """``from m import _x`` and ``alias._x`` where m is another service module."""
        out = [f"from {m} import {n}" for m, n in self.taken
               if m in MODULES and m != self.name and n.startswith("_")
               and not n.startswith("__")]
        for node in ast.walk(self.tree):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                    and node.value.id in self.aliases and node.attr.startswith("_")
                    and not node.attr.startswith("__")):
                out.append(f"{self.aliases[node.value.id]}.{node.attr}")
        return out


SOURCES = {name: Source(name, path) for name, path in MODULES.items()}
CORE_SOURCES = {name: Source(name, path, CORE_MODULES, "graspcore")
                for name, path in CORE_MODULES.items()}


def test_the_scan_sees_the_service() -> None:
    assert {"service.api.app", "service.jobs.runner", "service.catalog.demos",
            "service.routes.adapt", "service.storage.repository"} <= set(SOURCES)
    assert "service.jobs.runner" in SOURCES["service.jobs.broker"].deps
    assert "service.routes.adapt" in SOURCES["service.api.app"].deps


@pytest.mark.parametrize("name", sorted(SOURCES))
def test_no_module_uses_another_modules_private_names(name: str) -> None:
    assert SOURCES[name].private_uses() == []


def test_only_the_routes_and_the_app_factory_import_routes() -> None:
    allowed = {"service.api.app"}
    offenders = sorted(
        f"{s.name} -> {d}" for s in SOURCES.values() for d in s.deps
        if d.startswith("service.routes.") and s.name not in allowed
        and not s.name.startswith("service.routes"))
    assert offenders == []


def _cycle(sources: dict[str, Source] = SOURCES) -> list[str] | None:
    """One import cycle among the modules of ``sources`` (the service's unless told), or None."""
    state: dict[str, int] = {}  # 1: on the stack, 2: done
    stack: list[str] = []

    def visit(name: str) -> list[str] | None:
        state[name] = 1
        stack.append(name)
        for dep in sorted(sources[name].deps):
            if state.get(dep) == 1:
                return [*stack[stack.index(dep):], dep]
            if dep not in state:
                found = visit(dep)
                if found:
                    return found
        stack.pop()
        state[name] = 2
        return None

    for name in sorted(sources):
        if name not in state:
            found = visit(name)
            if found:
                return found
    return None


def test_no_import_cycles_among_service_modules() -> None:
    assert _cycle() is None, " -> ".join(_cycle() or [])


def test_the_scan_sees_graspcore() -> None:
    assert {"graspcore.pipeline", "graspcore.grippers.solve", "graspcore.grippers.hand_ik",
            "graspcore.grippers.approach"} <= set(CORE_SOURCES)
    # a lazy import inside a function counts: solve dispatches to hand_ik inside solve()
    assert "graspcore.grippers.hand_ik" in CORE_SOURCES["graspcore.grippers.solve"].deps
    assert "graspcore.grippers.approach" in CORE_SOURCES["graspcore.grippers.hand_ik"].deps


def test_the_cycle_check_finds_a_cycle() -> None:
    # hand_ik importing solve back, as it did before graspcore.grippers.approach
    from types import SimpleNamespace

    fake = {"graspcore.grippers.solve": SimpleNamespace(deps={"graspcore.grippers.hand_ik"}),
            "graspcore.grippers.hand_ik": SimpleNamespace(deps={"graspcore.grippers.solve"})}
    assert _cycle(fake) == ["graspcore.grippers.hand_ik",  # type: ignore[arg-type]
                            "graspcore.grippers.solve", "graspcore.grippers.hand_ik"]


def test_no_import_cycles_among_graspcore_modules() -> None:
    found = _cycle(CORE_SOURCES)
    assert found is None, " -> ".join(found or [])


@pytest.mark.parametrize("package", ["service.jobs", "service.catalog", "service.storage"])
def test_the_layers_below_the_api_import_no_web_framework(package: str) -> None:
    offenders = sorted(f"{s.name} imports {x}" for s in SOURCES.values()
                       if s.name.startswith(package) for x in s.external if x in WEB)
    assert offenders == []


def test_the_celery_worker_reaches_no_web_framework() -> None:
    seen, todo = set(), ["service.jobs.broker"]
    while todo:
        name = todo.pop()
        if name not in seen:
            seen.add(name)
            todo.extend(SOURCES[name].deps)
    reached = sorted(f"{n} imports {x}" for n in seen for x in SOURCES[n].external if x in WEB)
    assert reached == []
    assert not any(n.startswith(("service.routes", "service.api")) for n in seen)
