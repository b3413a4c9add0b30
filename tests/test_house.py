"""The house rules of docs/architecture.md, checked on the source: no import runs back up a
floor, and no function takes more than 8 parameters (click commands aside)."""

import ast
from pathlib import Path

from conftest import ROOT

SOGT = ROOT / "sogt"
# docs/architecture.md's floors; a module may import from its own floor's package or above.
FLOORS = {"gt": 1, "bop": 2, "catalog": 3, "scene": 4, "render": 5, "jobs": 6, "train": 6, "eval": 7}
TOP = ("cli", "testing")  # above every floor


def _floor(module: str) -> int | None:
    """The floor of sogt's `module` (dotted, without 'sogt.'), 0 for the foundation."""
    head = module.split(".")[0]
    if head in TOP:
        return 99
    return FLOORS.get(head, 0)


def _imports(path: Path) -> list[str]:
    """The sogt modules `path` imports (dotted, without 'sogt.'), resolved from relative imports."""
    package = path.relative_to(SOGT).with_suffix("").parts[:-1]
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = list(package[:len(package) - node.level + 1])
            target = ".".join(base + ([node.module] if node.module else []))
            found += [f"{target}.{a.name}".strip(".") if not node.module else target for a in node.names]
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("sogt."):
            found.append(node.module[5:])
    return found


def test_no_import_runs_back_up_a_floor():
    wrong = []
    for path in sorted(SOGT.rglob("*.py")):
        module = ".".join(path.relative_to(SOGT).with_suffix("").parts)
        here = _floor(module)
        for target in _imports(path):
            there = _floor(target)
            same_package = target.split(".")[0] == module.split(".")[0]
            if there > here and not same_package or (here == there == 6 and not same_package):
                wrong.append(f"{module} imports {target}")
    assert wrong == []


def test_no_function_takes_more_than_eight_parameters():
    wide = []
    for path in sorted(SOGT.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            args = node.args
            names = [a.arg for a in args.posonlyargs + args.args + args.kwonlyargs]
            count = len(names) - (names[:1] in (["self"], ["cls"]))
            command = any("click" in ast.unparse(d) or "command" in ast.unparse(d) for d in node.decorator_list)
            if count > 8 and not command:
                wide.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({count})")
    assert wide == []


def _defined(path: Path) -> set[str]:
    """The names a module defines at its top level."""
    names = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names |= {n.id for t in targets for n in ast.walk(t) if isinstance(n, ast.Name)}
    return names


def test_every_module_has_a_test_file_of_its_name_that_imports_it():
    """sogt/PKG/NAME.py is tested directly in tests/PKG/test_NAME.py (docs/architecture.md):
    the test file imports the module, or names it defines through its package."""
    missing = []
    for path in sorted(SOGT.rglob("*.py")):
        if path.name == "__init__.py":
            continue
        parts = path.relative_to(SOGT).with_suffix("").parts
        test = ROOT.joinpath("tests", *parts[:-1], f"test_{parts[-1]}.py")
        module, package = ".".join(("sogt",) + parts), ".".join(("sogt",) + parts[:-1])
        if not test.is_file():
            missing.append(f"{test.relative_to(ROOT)} (none)")
            continue
        imported, through_package = set(), set()
        for node in ast.walk(ast.parse(test.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                imported |= {node.module} | {f"{node.module}.{a.name}" for a in node.names}
                if node.module == package:
                    through_package |= {a.name for a in node.names}
            elif isinstance(node, ast.Import):
                imported |= {a.name for a in node.names}
        if module not in imported and not through_package & _defined(path):
            missing.append(f"{test.relative_to(ROOT)} (does not import {module})")
    assert missing == []
