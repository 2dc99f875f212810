"""The house's import direction: teleop → retarget → tracker, and inside tracker the core (the hand
model, the fit and the shared types) never imports the sensors or the synthetic world.

Every import is read from the source (module level and inside functions, absolute and relative), so
a lazy import inside a function breaks the rule as much as one at the top."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: the tracker's edges and tools over the core; every other module of ``tracker`` (a new one too) is
#: core and must work with no sensor and no synthetic world present
NOT_CORE = ("tracker.sources", "tracker.sim", "tracker.preview", "tracker.track_file", "tracker.pointcloud")
#: (importer prefix, forbidden prefixes)
RULES = [
    ("tracker", ("teleop", "retarget", "tests", "benchmarks")),
    ("retarget", ("teleop", "tests", "benchmarks")),
    ("teleop", ("tests", "benchmarks")),
]
CORE_FORBIDDEN = ("tracker.sources", "tracker.sim")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of(source: str, module: str, is_package: bool) -> set[str]:
    """Absolute names of every module that ``source`` (the module ``module``) imports, with the
    import statement or by a constant string given to ``importlib.import_module`` / ``__import__``."""
    out = set()
    package = module if is_package else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, str):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            if name in ("import_module", "__import__"):
                out.add(node.args[0].value)
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            out.add(name)
            out.update(f"{name}.{a.name}" for a in node.names)  # `from tracker import sim`
    return out


def _under(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def is_core(module: str) -> bool:
    return _under(module, "tracker") and not any(_under(module, c) for c in NOT_CORE)


def violations(module: str, imported: set[str]) -> list[str]:
    bad = []
    for importer, forbidden in RULES:
        if _under(module, importer):
            bad += [f"{module} imports {n}" for n in sorted(imported) if any(_under(n, f) for f in forbidden)]
    if is_core(module):
        bad += [f"{module} (tracker core) imports {n}" for n in sorted(imported)
                if any(_under(n, f) for f in CORE_FORBIDDEN)]
    return bad


def all_modules():
    for pkg in ("tracker", "retarget", "teleop"):
        for p in sorted((ROOT / pkg).rglob("*.py")):
            yield p


def test_import_direction():
    bad = []
    for p in all_modules():
        mod = module_name(p)
        bad += violations(mod, imports_of(p.read_text(), mod, p.name == "__init__.py"))
    assert not bad, "imports against the house's direction:\n" + "\n".join(bad)


def test_the_core_is_where_the_docs_say():
    # the core's packages exist and hold the tracker itself: a rename must update CORE
    assert (ROOT / "tracker" / "fit" / "tracker.py").is_file() and (ROOT / "tracker" / "model" / "hand_model.py").is_file()
    assert is_core("tracker.fit.tracker") and is_core("tracker.model.hand_model") and is_core("tracker.frame")
    assert not is_core("tracker.sources.kinect") and not is_core("tracker.sim.render")


@pytest.mark.parametrize("module,source,is_pkg,expected", [
    ("tracker.fit.tracker", "def f():\n    from teleop.replay import McapSource\n", False, "imports teleop.replay"),
    ("tracker.fit.tracker", "from tracker.sim.motion import GESTURES\n", False, "(tracker core) imports tracker.sim"),
    ("tracker.fit.tracker", "from ..sources import kinect\n", False, "(tracker core) imports tracker.sources"),
    ("tracker.model", "from . import sim\n", True, None),  # tracker.model.sim: no such layer, allowed
    ("tracker.frame", "from tracker import sim\n", False, "(tracker core) imports tracker.sim"),
    ("retarget.retargeter", "import teleop.bus\n", False, "imports teleop.bus"),
    ("tracker.fit.solver", "import importlib\nm = importlib.import_module('teleop.replay')\n", False,
     "imports teleop.replay"),
    ("tracker.newcore", "import tracker.sources.kinect\n", False, "(tracker core) imports tracker.sources"),
    ("tracker.sources.kinect", "from tracker.sim.kinect_noise import RAW_INVALID\n", False, None),
    ("teleop.cli", "from retarget.retargeter import Retargeter\n", False, None),
])
def test_the_rule_catches_what_it_must(module, source, is_pkg, expected):
    found = violations(module, imports_of(source, module, is_pkg))
    if expected is None:
        assert found == []
    else:
        assert any(expected in v for v in found), found
