"""The import rules of docs/ARCHITECTURE.md: no pipeline code imports the simulator, no service
imports another service, shared packages import no process."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ("schemas", "runtime", "canbus", "crane", "cameras", "models")


def imported_packages(path: Path) -> set[str]:
    """Dotted top-level names (and services.<name>) that a module imports."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
    return {".".join(n.split(".")[:2]) if n.startswith("services.") else n.split(".")[0] for n in names}


def modules(package: str):
    return sorted((ROOT / package).rglob("*.py"))


@pytest.mark.parametrize("package", SHARED)
def test_shared_packages_import_no_process_and_no_simulator(package):
    for path in modules(package):
        bad = {n for n in imported_packages(path) if n == "sim" or n.startswith("services")}
        assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


def test_services_import_neither_the_simulator_nor_another_service():
    services = [p for p in (ROOT / "services").iterdir() if (p / "__init__.py").exists()]
    assert len(services) >= 10
    for service in services:
        for path in modules(f"services/{service.name}"):
            names = imported_packages(path)
            assert "sim" not in names, f"{path.relative_to(ROOT)} imports sim"
            others = {n for n in names if n.startswith("services.") and n != f"services.{service.name}"}
            assert not others, f"{path.relative_to(ROOT)} imports {sorted(others)}"


def test_only_the_simulator_reads_simulator_truth():
    for package in ("services",) + SHARED:
        for path in modules(package):
            text = path.read_text()
            assert "sim_truth" not in text and "loader/sim/truth" not in text or package == "schemas", \
                f"{path.relative_to(ROOT)} mentions simulator truth"
