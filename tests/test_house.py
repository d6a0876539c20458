"""The house as a newcomer walks it: imports point down and never in a circle, no function a
reader has to scroll, and the README's map names every room of the core.

Read from the sources (``ast``), never by importing them, so the test sees every import
statement, including those inside functions, and every import by name of a project module.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("viewplan", "rerun_blueprints", "tasks", "flows", "bench")
#: a package may import only packages of its own floor or below (the command line is flows/cli.py)
FLOOR = {"viewplan": 0, "rerun_blueprints": 0, "tasks": 1, "flows": 2, "bench": 3}
#: what the pure core never imports (orchestration, storage, recording)
CORE_FORBIDDEN = ("prefect", "prefect_dask", "zarr", "rerun", "dask", "distributed")
MAX_FUNCTION_LINES = 80


def _modules() -> dict[str, Path]:
    out = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


MODULES = _modules()


def _resolve(name: str) -> str | None:
    """The project module a dotted name lives in (``viewplan.x.f`` -> ``viewplan.x``), or None."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _imported_names(module: str, path: Path) -> list[tuple[str, int]]:
    """Every (dotted name, line) a module imports: statements anywhere, and ``import_module("...")``."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    out: list[tuple[str, int]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            mod = ".".join([*base, node.module] if node.module else base)
            out += [(mod, node.lineno)] + [(f"{mod}.{a.name}", node.lineno) for a in node.names]
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) == "import_module":
            if node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str):
                out.append((node.args[0].value, node.lineno))
    return out


def _graph() -> dict[str, set[str]]:
    """module -> project modules it imports (an import of a package's submodule is an arrow to the
    submodule, not to the package: Python runs the package's ``__init__`` first, but a cycle through
    an ``__init__`` that only names its submodules is no cycle a reader follows)."""
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    for module, path in MODULES.items():
        for name, _ in _imported_names(module, path):
            target = _resolve(name)
            if target is not None and target != module:
                graph[module].add(target)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def test_the_cycle_finder_finds_a_cycle():
    # a test that cannot fail is a defect: the finder sees a three-module cycle and a clean chain
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []


def test_no_import_cycle():
    assert _cycles(_graph()) == []


def test_imports_point_down_only():
    wrong = []
    for module, targets in _graph().items():
        for target in targets:
            if FLOOR[target.split(".")[0]] > FLOOR[module.split(".")[0]]:
                wrong.append(f"{module} -> {target}")
    assert wrong == [], "an arrow goes up a floor (flows -> tasks -> viewplan; bench on top)"


def test_the_core_imports_no_orchestration_storage_or_recording():
    wrong = []
    for module, path in MODULES.items():
        if module.split(".")[0] != "viewplan":
            continue
        for name, line in _imported_names(module, path):
            if name.split(".")[0] in CORE_FORBIDDEN:
                wrong.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
    assert wrong == []


def test_no_project_module_is_imported_by_name():
    # importlib.import_module("tasks.x") hides an arrow from readers and tools without removing it
    hidden = []
    for module, path in MODULES.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) == "import_module":
                arg = node.args[0] if node.args else None
                if isinstance(arg, ast.Constant) and _resolve(str(arg.value)) is not None:
                    hidden.append(f"{path.relative_to(ROOT)}:{node.lineno} imports {arg.value} by name")
    assert hidden == []


def _code_lines(node: ast.AST, lines: list[str]) -> int:
    """Lines of code of a function: its source lines less its docstring, blank lines and comments."""
    body = node.body
    doc: set[int] = set()
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) and isinstance(body[0].value.value, str):
        doc = set(range(body[0].lineno, body[0].end_lineno + 1))
    count = 0
    for number in range(node.lineno, node.end_lineno + 1):
        text = lines[number - 1].strip()
        if number not in doc and text and not text.startswith("#"):
            count += 1
    return count


def test_no_function_over_80_lines_of_code():
    long = []
    for module, path in MODULES.items():
        source = path.read_text(encoding="utf-8")
        lines = source.splitlines()
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = _code_lines(node, lines)
                if n > MAX_FUNCTION_LINES:
                    long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({n} lines)")
    assert long == [], "split along the steps the function comments, each step named"


def _readme_map() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    match = re.search(r"^## Where things are\n(.*?)(?=^## )", text, flags=re.M | re.S)
    assert match, "README.md has no '## Where things are' section"
    return match.group(1)


def _rooms() -> list[str]:
    """What the map must name: every top-level module and subpackage of the core and of tasks/,
    and each top-level folder, as the paths a reader types (``viewplan/coverage/``, ``tasks/segments.py``)."""
    rooms = ["viewplan/", "tasks/", "flows/", "rerun_blueprints/", "bench/", "tests/", "data/"]
    for package in ("viewplan", "tasks"):
        for path in sorted((ROOT / package).iterdir()):
            if path.name.startswith(("_", ".")):
                continue
            if path.is_dir() and (path / "__init__.py").is_file():
                rooms.append(f"{package}/{path.name}/")
            elif path.suffix == ".py":
                rooms.append(f"{package}/{path.name}")
    return rooms


def _mapped_rooms(text: str) -> set[str]:
    """The paths the map's tree names: a folder at the block's margin, its rooms two spaces in
    (several on one line allowed); anything indented further is a description."""
    rooms: set[str] = set()
    folder = ""
    for line in text.splitlines():
        if not line.startswith("    ") or not line.strip():
            continue
        body = line[4:]
        indent = len(body) - len(body.lstrip())
        names = []
        for word in body.split():
            if not re.fullmatch(r"\w+/|\w+\.py", word):
                break
            names.append(word)
        if indent == 0 and names:
            folder = names[0]
            rooms.add(folder)
        elif indent == 2:
            rooms.update(folder + name for name in names)
    return rooms


def test_the_readme_map_names_every_room():
    mapped = _mapped_rooms(_readme_map())
    missing = [room for room in _rooms() if room not in mapped]
    assert missing == [], "add them to README.md's 'Where things are'"


def test_the_map_check_sees_a_missing_room():
    rooms = _rooms()
    assert "viewplan/coverage/" in rooms and "viewplan/config.py" in rooms and "tasks/segments.py" in rooms
    assert "viewplan/_open3d.py" not in rooms  # private helpers are not rooms
    mapped = _mapped_rooms("    viewplan/    core\n      coverage/  what is measured\n      config.py\n"
                           "                   geometry/ (a description, not a room)\n    tasks/\n      a.py b.py  two\n")
    assert mapped == {"viewplan/", "viewplan/coverage/", "viewplan/config.py", "tasks/", "tasks/a.py", "tasks/b.py"}


@pytest.mark.parametrize("package", ["viewplan/geometry", "viewplan/coverage", "viewplan/selection", "viewplan/ordering",
                                     "viewplan/robot", "tasks/recording"])
def test_every_subpackage_says_what_it_owns(package):
    init = ROOT / package / "__init__.py"
    tree = ast.parse(init.read_text(encoding="utf-8"))
    doc = ast.get_docstring(tree)
    assert doc and len(doc) > 80, f"{package}/__init__.py needs a docstring saying what it owns"
    names = {t.id for n in tree.body if isinstance(n, ast.Assign) for t in n.targets if isinstance(t, ast.Name)}
    assert "__all__" in names, f"{package}/__init__.py needs an __all__ of what others may call"


# ---------------------------------------------------------------------------------------- what the code says

#: a line that tells history instead of what the code does: a tracker entry (an issue number, in any
#: spelling) or a development step; the git log keeps that, a clone's reader has no tracker
HISTORY = re.compile(r"\bissues?\s*#?\s*\d|\(issues?\b|\bbefore issue\b|\bthis issue\b|\bissue's\b|\bitem \d+(\.\d+)?:|"
                     r"\b[Ss]tops? (1\d|[2-9]\d)\b", re.I)
#: where the house rule holds: the code, its tests, help texts and messages (all in these trees)
HISTORY_TREES = (*PACKAGES, "tests")


def _history_lines(text: str) -> list[tuple[int, str]]:
    return [(n, line.strip()) for n, line in enumerate(text.splitlines(), 1) if HISTORY.search(line)]


def test_the_history_check_sees_history():
    # a test that cannot fail is a defect
    for line in ("# added in issue 17", '"""Known failure (b) of Issue 20."""', "help='section (issue 9: parts)'",
                 "problems.append('recorded before issue 5?')", "# stop 23's figures", "see issues 5 and 12",
                 "fixed for #25 (issue #25)"):
        assert _history_lines(line), line
    for line in ("the tour's stop 0", "a plan of 12 stops", "tissue 5 mm", "each issue of the recording"):
        assert not _history_lines(line), line


def test_no_line_of_code_tests_or_help_tells_history():
    found = []
    for tree in HISTORY_TREES:
        for path in sorted((ROOT / tree).rglob("*.py")):
            if path == Path(__file__).resolve():
                continue  # this file holds the examples the check must see
            found += [f"{path.relative_to(ROOT)}:{n}: {line[:120]}" for n, line in _history_lines(path.read_text(encoding="utf-8"))]
    assert found == [], "say what the code does and why; the history is the git log's"


def test_the_readme_tells_no_tracker_history():
    lines = [f"README.md:{n}: {line[:120]}" for n, line in _history_lines((ROOT / "README.md").read_text(encoding="utf-8"))]
    assert lines == [], "the README says what is, with its figures' machine and settings; the git log keeps the history"


# ---------------------------------------------------------------------------------------- one strict base, one name


def test_every_configuration_section_has_the_one_strict_base():
    """Every pydantic model of the core derives from `viewplan._strict.StrictSettings` (no copy of its rules
    elsewhere), and every section reachable from the plan's configuration refuses unknown keys and non-finite
    numbers."""
    import typing

    from pydantic import BaseModel

    from viewplan._strict import StrictSettings
    from viewplan.config import PlanConfig

    copies = []
    for path in sorted((ROOT / "viewplan").rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef) and any(getattr(b, "id", getattr(b, "attr", "")) == "BaseModel" for b in node.bases):
                copies.append(f"{path.relative_to(ROOT)} {node.name}")
            if isinstance(node, ast.Call) and getattr(node.func, "id", getattr(node.func, "attr", "")) == "ConfigDict":
                copies.append(f"{path.relative_to(ROOT)} ConfigDict(...)")
    assert copies == ["viewplan/_strict.py StrictSettings", "viewplan/_strict.py ConfigDict(...)"], copies

    def sections(model, seen):
        if model in seen:
            return
        seen.add(model)
        for info in model.model_fields.values():
            stack = [info.annotation]
            while stack:
                t = stack.pop()
                stack += list(typing.get_args(t))
                if isinstance(t, type) and issubclass(t, BaseModel):
                    sections(t, seen)

    found: set = set()
    sections(PlanConfig, found)
    assert len(found) > 15
    for model in found:
        assert issubclass(model, StrictSettings), model
        assert model.model_config.get("allow_inf_nan") is False and model.model_config.get("extra") == "forbid", model


def _twins(stems: list[str]) -> list[list[str]]:
    """Module names of one folder that differ only by a suffix (``sampling``/``samples``, ``scale``/``scaling``)."""
    groups: dict[str, list[str]] = {}
    for stem in stems:
        groups.setdefault(re.sub(r"(ings|ing|es|s|e)$", "", stem.lstrip("_")), []).append(stem)
    return sorted(sorted(v) for v in groups.values() if len(v) > 1)


def test_the_twin_check_sees_twins():
    assert _twins(["sampling", "samples", "scale", "scaling", "tour", "masks", "grid"]) == [["samples", "sampling"],
                                                                                           ["scale", "scaling"]]


def test_no_two_modules_differ_by_a_suffix_alone():
    found = []
    for package in PACKAGES:
        for folder in [ROOT / package, *[p for p in (ROOT / package).rglob("*") if p.is_dir() and (p / "__init__.py").is_file()]]:
            stems = [p.stem for p in folder.glob("*.py") if p.stem != "__init__"]
            stems += [p.name for p in folder.iterdir() if p.is_dir() and (p / "__init__.py").is_file()]
            found += [f"{folder.relative_to(ROOT)}: {' / '.join(t)}" for t in _twins(stems)]
    assert found == [], "name each module for what it makes"
