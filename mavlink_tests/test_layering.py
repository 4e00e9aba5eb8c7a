"""The package's layering and module sizes, read from the source with `ast` (nothing imported).

The developers' guide: vehicle/ -> physics/ -> control/ -> autopilot/ -> mavlink/ -> sim/,
then campaigns, report and CLI; lower layers never import higher ones; one module, one job,
under about 500 lines. Every `import` and `from ... import` counts, at module level or inside
a function (a lazy import is still a dependency).
"""

from __future__ import annotations

import ast
import re
from collections.abc import Iterable, Iterator
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "octo_sitl"

# Rank of each top-level module or package of octo_sitl/: a module may import its own rank
# and below, never above. Same rank = peers.
RANKS: dict[str, int] = {
    # Foundation, imported from every layer; they import nothing above it.
    "__init__": 0,  # __version__
    "errors": 0,  # ConfigError
    "yaml_io": 0,  # YAML with libyaml
    "_numba_cache": 0,  # kernel cache per source version
    "_numba_prime": 0,  # numba's CPU target loaded once
    "_disk_memo": 0,  # slow start-up results per source version
    "run_dir": 0,  # run folders
    "progress": 0,  # progress lines
    "actuators": 0,  # controls <-> rotor speeds (PX4's actuator map; plant and autopilot)
    "log": 0,  # FlightLog
    "ulog": 0,  # ULog writer
    "ulog_topics": 0,  # PX4's ULog formats
    "flight_ulog": 0,  # log.ulg of a run (log + ulog)
    # The data flow.
    "vehicle": 1,
    "physics": 2,
    "control": 3,
    # PX4 parameter files generated from the airframe (airframe_files, tuning: control's PX4
    # model, physics' sensors); the autopilot reads the parameters real PX4 would fly.
    "px4": 4,
    "autopilot": 5,
    "mavlink": 6,  # gcs/ serves the autopilot
    "sim": 7,
    # A flight's references (sim/references.py) and its disturbance: a sim input, with sim.
    "scenario": 7,
    # Above the simulation: reports read flights, campaigns fly and report them, tune runs
    # campaigns, the CLI wires everything.
    "report": 8,
    "campaign": 9,
    "tune": 10,
    "cli": 11,
}

MAX_LINES = 500
# Modules allowed over MAX_LINES, with the reason (each must really be over: none today).
OVER_LIMIT: dict[str, str] = {}


def _modules() -> list[Path]:
    return sorted(PACKAGE.rglob("*.py"))


def _name(path: Path) -> str:
    """Dotted module name of a file under PACKAGE (a package's __init__: the package)."""
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _exists(dotted: str) -> bool:
    rel = Path(*dotted.split("."))
    base = PACKAGE.parent / rel
    return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()


def _statements(body: list[ast.stmt]) -> Iterator[ast.stmt]:
    """Every statement in `body`, nested ones too (function, class, if, try, with, loop and
    match bodies)."""
    for node in body:
        yield node
        for field in ("body", "orelse", "finalbody", "handlers", "cases"):
            inner = getattr(node, field, None)
            if isinstance(inner, list):
                yield from _statements(inner)


def _package(path: Path) -> str:
    name = _name(path)
    return name if path.name == "__init__.py" else name.rpartition(".")[0]


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, octo_sitl module) of every import in the file `path`, from its whole AST."""
    return _imports_in(path.read_text(), _package(path))


def _imports_in(source: str, package: str) -> list[tuple[int, str]]:
    return _modules_of(_statements(ast.parse(source).body), package, 0)


# An import statement starts its line (ruff's E701/E702 forbid `if x: import y` and `a; import b`)
_IMPORT_LINE = re.compile(r"[ \t]*(?:from[ \t]+[\w.]+[ \t]+import\b|import[ \t]+\w)")


def _quick_imports(path: Path) -> list[tuple[int, str]]:
    return _quick_imports_in(path.read_text(), _package(path))


def _quick_imports_in(source: str, package: str) -> list[tuple[int, str]]:
    """What `_imports` finds, faster (parsing all 30,000 lines takes seconds on a loaded
    machine): only the lines that start an import statement (with their continuation lines)
    go through `ast.parse`. A line of prose that parses as an import (a docstring's example)
    may be reported too: the caller confirms with `_imports`."""
    lines = source.splitlines()
    out: list[tuple[int, str]] = []
    for i, line in enumerate(lines):
        if not _IMPORT_LINE.match(line):
            continue
        text, j = line.strip(), i
        while (text.count("(") > text.count(")") or text.endswith("\\")) and j + 1 < len(lines):
            j += 1
            text += "\n" + lines[j]
        try:
            tree = ast.parse(text)
        except SyntaxError:
            continue  # prose that starts with "from" or "import"
        out += _modules_of(tree.body, package, i)
    return out


def _modules_of(nodes: Iterable[ast.stmt], package: str, line0: int) -> list[tuple[int, str]]:
    """(line0 + line, octo_sitl module) of the import statements among `nodes`, modules of
    `package`: for `from m import x`, m and, when it is a module of its own, m.x."""
    out: list[tuple[int, str]] = []
    for node in nodes:
        if isinstance(node, ast.Import):
            out += [(line0 + node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.append((line0 + node.lineno, mod))
            out += [(line0 + node.lineno, f"{mod}.{a.name}") for a in node.names
                    if _exists(f"{mod}.{a.name}")]
    return [(line, m) for line, m in out if m == "octo_sitl" or m.startswith("octo_sitl.")]


def _top(dotted: str) -> str:
    """The top-level module or package of an octo_sitl module ("__init__" for the root)."""
    parts = dotted.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def test_every_top_level_module_has_a_rank():
    """A new top-level module or package must be placed in RANKS (honestly, by what it
    imports and who imports it), or the layering check could not judge it."""
    tops = {_top(_name(p)) for p in _modules()}
    missing = sorted(tops - set(RANKS))
    assert not missing, f"top-level modules without a rank in RANKS: {missing}"
    stale = sorted(set(RANKS) - tops)
    assert not stale, f"RANKS names modules that do not exist: {stale}"


def test_no_module_imports_a_higher_layer():
    """Each file's imports of octo_sitl stay at its own rank or below; the failure names
    every offending file:line -> module with both ranks."""
    bad = []
    for path in _modules():
        rank = RANKS[_top(_name(path))]
        found = _quick_imports(path)
        if any(RANKS.get(_top(mod), -1) > rank for _, mod in found):
            found = _imports(path)  # confirmed on the whole AST (a docstring's example?)
        for line, mod in found:
            target = RANKS.get(_top(mod))
            if target is not None and target > rank:
                bad.append(f"{path.relative_to(PACKAGE.parent)}:{line} -> {mod} "
                           f"(rank {rank} imports rank {target})")
    assert not bad, "imports of a higher layer:\n" + "\n".join(bad)


PROBE = '''"""A module.

    from octo_sitl.cli import main
(a docstring's example: prose to the AST, an import to the quick scan)
"""
from octo_sitl import yaml_io
from octo_sitl.control.fuzzy import (
    SYSTEMS,
)


def f():
    from ..control import fuzzy
    import octo_sitl.sim.loop, \\
        octo_sitl.report.table
'''


def test_the_checker_sees_lazy_relative_and_multiline_imports():
    """The scan counts imports inside functions, relative and multi-line ones, resolves
    `from package import module` to the module, and the quick scan finds what the whole AST
    has (a check that finds nothing would pass vacuously)."""
    full = _imports_in(PROBE, "octo_sitl.vehicle")
    assert sorted(full) == [(6, "octo_sitl"), (6, "octo_sitl.yaml_io"),
                            (7, "octo_sitl.control.fuzzy"), (13, "octo_sitl.control"),
                            (13, "octo_sitl.control.fuzzy"), (14, "octo_sitl.report.table"),
                            (14, "octo_sitl.sim.loop")]
    quick = _quick_imports_in(PROBE, "octo_sitl.vehicle")
    assert set(full) <= set(quick)
    assert set(quick) - set(full) == {(3, "octo_sitl.cli")}  # confirmed away by the AST
    for rel in ("vehicle/airframe.py", "sim/autopilot_runner.py", "px4/airframe_files.py",
                "cli/stack.py"):
        path = PACKAGE / rel
        assert sorted(_quick_imports(path)) == sorted(_imports(path)), rel
    assert RANKS[_top("octo_sitl.control.fuzzy")] > RANKS["vehicle"]
    assert _top("octo_sitl") == "__init__" and RANKS[_top("octo_sitl.sim.loop")] == 7


def test_modules_stay_under_the_size_limit():
    """No module over MAX_LINES lines except the documented OVER_LIMIT list (printed), and
    every listed module is really over (the list does not go stale)."""
    sizes = {str(p.relative_to(PACKAGE.parent)): len(p.read_text().splitlines())
             for p in _modules()}
    over = {f: n for f, n in sizes.items() if n > MAX_LINES}
    for f, n in sorted(over.items()):
        print(f"{f}: {n} lines (allowed: {OVER_LIMIT.get(f, 'not listed')})")
    unlisted = sorted(f"{f} ({n} lines)" for f, n in over.items() if f not in OVER_LIMIT)
    assert not unlisted, f"modules over {MAX_LINES} lines: {unlisted}"
    stale = sorted(f for f in OVER_LIMIT if sizes.get(f, 0) <= MAX_LINES)
    assert not stale, f"OVER_LIMIT lists modules not over {MAX_LINES} lines: {stale}"
