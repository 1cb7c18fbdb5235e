"""The layer rules hold: models and control never import agents (nor anything above), and the
generic runner, factory and CLI name no concrete env (env specifics live in smppi_gym/suites)."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "smppi_gym"
ENV_IDS = ("PendulumSwingUp", "KartTrack", "Pendulum-v1")
GENERIC = [
    PACKAGE / "compare.py",
    PACKAGE / "evaluation.py",
    PACKAGE / "metrics.py",
    PACKAGE / "agents" / "factory.py",
    *sorted((PACKAGE / "cli").glob("*.py")),
    *sorted((PACKAGE / "runner").glob("*.py")),
]
ABOVE = ("smppi_gym.agents", "smppi_gym.suites", "smppi_gym.runner", "smppi_gym.studies")


def imported_modules(source: str, package: str) -> set[str]:
    """Every module ``source`` (a module of ``package``) imports, at any depth: function-level
    imports count too, relative ones are resolved."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                parts = parts[: len(parts) - (node.level - 1)]
                base = ".".join([*parts, base] if base else parts)
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names)
    return out


@pytest.mark.parametrize("layer", ["models", "control"])
def test_lower_layers_do_not_import_agents_or_above(layer):
    offenders = {}
    for path in sorted((PACKAGE / layer).rglob("*.py")):
        package = ".".join(path.relative_to(PACKAGE.parent).parts[:-1])
        mods = imported_modules(path.read_text(), package)
        offenders[str(path.relative_to(PACKAGE))] = sorted(m for m in mods if m.startswith(ABOVE))
    assert {k: v for k, v in offenders.items() if v} == {}


def test_the_import_parser_sees_relative_and_nested_imports():
    source = "def f():\n    from ..agents import factory\n    import smppi_gym.suites.kart\n"
    mods = imported_modules(source, "smppi_gym.models")
    assert {"smppi_gym.agents", "smppi_gym.agents.factory", "smppi_gym.suites.kart"} <= mods
    assert any(m.startswith(ABOVE) for m in mods)


@pytest.mark.parametrize("path", GENERIC, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_generic_code_names_no_env(path):
    text = path.read_text()
    assert [env for env in ENV_IDS if env in text] == []
