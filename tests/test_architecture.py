"""The rules of docs/architecture.md, kept by the code: package imports, no private imports."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "orchestrator"

# orchestrator subpackage -> the orchestrator subpackages it may import (docs/architecture.md)
ALLOWED = {
    "errors": set(),
    "files": set(),
    "stopping": {"errors"},
    "shipped": set(),
    "fmu": {"errors", "files", "shipped"},
    "scenario": {"fmu", "errors", "files", "shipped"},
    "cosim": {"fmu", "scenario", "errors", "files", "stopping", "shipped", "export"},
    "design": {"cosim", "fmu", "scenario", "errors", "files", "stopping", "shipped"},
    "export": {"cosim", "fmu", "scenario", "errors", "files", "shipped"},
    "study": {"design", "cosim", "export", "fmu", "scenario", "errors", "files", "stopping",
              "shipped"},
}


def _imports(path: Path):
    """(imported orchestrator module as dotted path, names) of every import in ``path``."""
    rel = path.relative_to(ROOT).with_suffix("")
    package = list(rel.parts[:-1]) if rel.name != "__init__" else list(rel.parts[:-1])
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            yield module, [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, []


def _modules():
    return sorted(p for p in PACKAGE.rglob("*.py"))


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_packages_import_only_what_the_architecture_allows(path):
    parts = path.relative_to(PACKAGE).with_suffix("").parts
    own = parts[0]
    if own in ("cli", "__init__", "__main__"):
        return
    allowed = ALLOWED[own] | {own}
    for module, _ in _imports(path):
        if not module.startswith("orchestrator."):
            continue
        target = module.split(".")[1]
        assert target in allowed, f"{path.relative_to(ROOT)} imports {module}"


@pytest.mark.parametrize("path", _modules() + sorted((ROOT / "slewgear").glob("*.py")),
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_no_private_name_is_imported_across_modules(path):
    for module, names in _imports(path):
        if module.startswith(("orchestrator", "slewgear")):
            private = [n for n in names if n.startswith("_") and not n.startswith("__")]
            assert not private, f"{path.relative_to(ROOT)} imports {private} from {module}"
