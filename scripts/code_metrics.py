"""Code metrics of the package: long functions, inner imports, private cross-package
imports and import cycles between subpackages.

    python scripts/code_metrics.py [--root src/flexcontact] [--max-lines 80] [--json PATH]

Counted on the source with ``ast`` (nothing is imported or run):

1. functions and methods longer than ``--max-lines`` lines, from the ``def`` line to the
   last line of the body (``end_lineno``; decorators not counted);
2. import statements inside a function body, those of an optional heavy dependency
   (``HEAVY``) marked;
3. private cross-package imports: an import in unit ``A`` of a module or name that starts
   with ``_`` inside a different unit ``B`` (``from ..lcp._principal import small_solve``
   in ``control``). A unit is a subpackage or a top-level module of the package; the
   private top-level units (``_checks.py``, ``_scalarize/``, ...) are shared helpers and
   may be imported from anywhere; dunder names (``__version__``) are not private;
4. import cycles between units: the graph of unit -> unit edges of every import (module
   level and inner), its strongly connected components with more than one unit. The
   package's own ``__init__`` (which re-exports the subpackages) is not a node.

Only the standard library is used. The exit status is 0 (a report, not a gate).
"""

from __future__ import annotations

import argparse
import ast
import json
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

#: Top-level names of optional or heavy dependencies, marked where imported in a function.
HEAVY = frozenset({"mujoco", "h5py", "dask", "distributed", "matplotlib", "plotly", "rich",
                   "hypothesis", "pyarrow", "pandas"})

DEFAULT_ROOT = Path(__file__).resolve().parent.parent / "src" / "flexcontact"


@dataclass
class LongFunction:
    file: str
    line: int
    name: str
    length: int


@dataclass
class InnerImport:
    file: str
    line: int
    function: str
    statement: str
    modules: list[str]
    heavy: bool


@dataclass
class PrivateImport:
    file: str
    line: int
    importer: str
    target: str
    private: list[str]
    statement: str


@dataclass
class Report:
    root: str
    files: int
    functions: int
    max_lines: int
    long_functions: list[LongFunction] = field(default_factory=list)
    inner_imports: list[InnerImport] = field(default_factory=list)
    private_imports: list[PrivateImport] = field(default_factory=list)
    edges: dict[str, dict[str, str]] = field(default_factory=dict)
    """unit -> {unit: "module" (some import at module level) or "inner" (only in functions)}."""
    cycles: list[list[str]] = field(default_factory=list)
    cycles_module_level: list[list[str]] = field(default_factory=list)
    """The cycles of the graph of module-level imports only (those that can fail at import
    time); a cycle of ``cycles`` absent here is closed only by imports inside functions."""

    def counts(self) -> dict:
        return {
            "files": self.files,
            "functions": self.functions,
            "long_functions": len(self.long_functions),
            "inner_imports": len(self.inner_imports),
            "inner_imports_heavy": sum(1 for i in self.inner_imports if i.heavy),
            "private_cross_package_imports": len(self.private_imports),
            "unit_edges": sum(len(v) for v in self.edges.values()),
            "import_cycles": len(self.cycles),
            "import_cycles_module_level": len(self.cycles_module_level),
        }

    def to_dict(self) -> dict:
        return {"root": self.root, "max_lines": self.max_lines, "counts": self.counts(),
                "long_functions": [asdict(x) for x in self.long_functions],
                "inner_imports": [asdict(x) for x in self.inner_imports],
                "private_imports": [asdict(x) for x in self.private_imports],
                "edges": self.edges, "cycles": self.cycles,
                "cycles_module_level": self.cycles_module_level}


# ---------------------------------------------------------------------------- imports


@dataclass
class _Import:
    """One imported thing: the absolute module it names and, for ``from M import x``, the
    name ``x`` (which may itself be a submodule)."""

    module: str
    name: str | None


def _module_name(path: Path, root: Path) -> tuple[str, bool]:
    """(dotted module name, is a package __init__) of a file under the package ``root``."""
    rel = path.relative_to(root.parent).with_suffix("")
    parts = list(rel.parts)
    is_pkg = parts[-1] == "__init__"
    if is_pkg:
        parts = parts[:-1]
    return ".".join(parts), is_pkg


def _resolve(node: ast.ImportFrom, module: str, is_pkg: bool) -> str:
    if node.level == 0:
        return node.module or ""
    package = module.split(".") if is_pkg else module.split(".")[:-1]
    base = package[:len(package) - (node.level - 1)] if node.level > 1 else package
    return ".".join(base + ([node.module] if node.module else []))


def _imports(node: ast.Import | ast.ImportFrom, module: str, is_pkg: bool) -> list[_Import]:
    if isinstance(node, ast.Import):
        return [_Import(alias.name, None) for alias in node.names]
    target = _resolve(node, module, is_pkg)
    return [_Import(target, alias.name) for alias in node.names]


def _is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


class _Unit:
    """Maps dotted names inside the package to its units (subpackages, top-level modules)."""

    def __init__(self, root: Path):
        self.package = root.name
        self.units = {p.name for p in root.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
        self.units |= {p.stem for p in root.glob("*.py") if p.stem != "__init__"}

    def of(self, dotted: str) -> str | None:
        """The unit of a module inside the package; '' for the package itself; None outside."""
        parts = dotted.split(".")
        if parts[0] != self.package:
            return None
        return parts[1] if len(parts) > 1 and parts[1] in self.units else ""

    def targets(self, imp: _Import) -> list[tuple[str, list[str]]]:
        """(unit, dotted path inside the unit) of what an import names inside the package."""
        unit = self.of(imp.module)
        if unit is None:
            return []
        parts = imp.module.split(".")[1:]
        if imp.name is not None and imp.name != "*":
            parts = parts + [imp.name]
        if unit == "":  # ``from flexcontact import io``: the name is the unit
            if parts and parts[0] in self.units:
                return [(parts[0], parts[1:])]
            return [("", parts)]
        return [(unit, parts[1:])]


# ---------------------------------------------------------------------------- analysis


class _Visitor(ast.NodeVisitor):
    def __init__(self, rel: str, module: str, is_pkg: bool, units: _Unit, report: Report):
        self.rel, self.module, self.is_pkg, self.units, self.r = rel, module, is_pkg, units, report
        self.stack: list[str] = []  # qualified names of enclosing classes / functions
        self.in_function = 0
        self.source_unit = units.of(module)

    def visit_ClassDef(self, node):
        self.stack.append(node.name)
        self.generic_visit(node)
        self.stack.pop()

    def _function(self, node):
        self.r.functions += 1
        length = node.end_lineno - node.lineno + 1
        qual = ".".join(self.stack + [node.name])
        if length > self.r.max_lines:
            self.r.long_functions.append(LongFunction(self.rel, node.lineno, qual, length))
        self.stack.append(node.name)
        self.in_function += 1
        self.generic_visit(node)
        self.in_function -= 1
        self.stack.pop()

    visit_FunctionDef = visit_AsyncFunctionDef = _function

    def _import(self, node):
        text = ast.unparse(node)
        imps = _imports(node, self.module, self.is_pkg)
        if self.in_function:
            mods = sorted({i.module for i in imps})
            roots = {m.split(".")[0] for m in mods}
            self.r.inner_imports.append(InnerImport(
                self.rel, node.lineno, ".".join(self.stack), text, mods,
                heavy=any(r in HEAVY for r in roots)))
        src = self.source_unit
        private: dict[str, list[str]] = {}  # target unit -> private parts, in order
        for imp in imps:
            for unit, inner in self.units.targets(imp):
                if src and unit and unit != src:
                    out = self.r.edges.setdefault(src, {})
                    if not self.in_function or unit not in out:
                        out[unit] = "inner" if self.in_function else "module"
                if unit and unit != src and not _is_private(unit):
                    names = private.setdefault(unit, [])
                    names += [p for p in inner if _is_private(p) and p not in names]
        for unit, names in private.items():
            if names:
                self.r.private_imports.append(PrivateImport(
                    self.rel, node.lineno, src or "(package)", unit, names, text))

    visit_Import = visit_ImportFrom = _import


def _sccs(edges: dict[str, list[str]]) -> list[list[str]]:
    """Strongly connected components (Tarjan, iterative), those with more than one node."""
    nodes = sorted(set(edges) | {v for vs in edges.values() for v in vs})
    index, low, on_stack, stack, out = {}, {}, set(), [], []
    counter = 0
    for start in nodes:
        if start in index:
            continue
        work = [(start, iter(sorted(edges.get(start, []))))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(edges.get(w, [])))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return sorted(out)


def analyse(root: Path, max_lines: int = 80) -> Report:
    root = root.resolve()
    units = _Unit(root)
    files = sorted(root.rglob("*.py"))
    report = Report(root=root.name, files=len(files), functions=0, max_lines=max_lines)
    for path in files:
        rel = path.relative_to(root.parent).as_posix()
        module, is_pkg = _module_name(path, root)
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=rel)
        _Visitor(rel, module, is_pkg, units, report).visit(tree)
    report.long_functions.sort(key=lambda f: -f.length)
    report.edges = {k: dict(sorted(v.items())) for k, v in sorted(report.edges.items())}
    report.cycles = _sccs({k: list(v) for k, v in report.edges.items()})
    report.cycles_module_level = _sccs(
        {k: [u for u, kind in v.items() if kind == "module"] for k, v in report.edges.items()})
    return report


def _cycle_edges(report: Report, comp: list[str]) -> list[str]:
    members = set(comp)
    return [f"{a} -> {b} ({kind})" for a in comp
            for b, kind in report.edges.get(a, {}).items() if b in members]


def format_report(report: Report) -> str:
    c = report.counts()
    rows = [
        ("Python files", c["files"]),
        ("functions and methods", c["functions"]),
        (f"functions longer than {report.max_lines} lines", c["long_functions"]),
        ("imports inside functions", c["inner_imports"]),
        ("  of an optional heavy dependency", c["inner_imports_heavy"]),
        ("private cross-package imports", c["private_cross_package_imports"]),
        ("unit -> unit import edges", c["unit_edges"]),
        ("import cycles (SCCs > 1 unit)", c["import_cycles"]),
        ("  of module-level imports only", c["import_cycles_module_level"]),
    ]
    width = max(len(r[0]) for r in rows)
    lines = [f"code metrics of {report.root}", "", f"{'metric':<{width}}  count",
             f"{'-' * width}  -----"]
    lines += [f"{name:<{width}}  {value:>5}" for name, value in rows]

    lines += ["", f"functions longer than {report.max_lines} lines:"]
    lines += [f"  {f.file}:{f.line}  {f.name}  {f.length} lines" for f in report.long_functions]
    if not report.long_functions:
        lines.append("  (none)")

    lines += ["", "imports inside functions ([heavy]: optional heavy dependency):"]
    for i in report.inner_imports:
        mark = "[heavy] " if i.heavy else ""
        lines.append(f"  {i.file}:{i.line}  {i.function}: {mark}{i.statement}")
    if not report.inner_imports:
        lines.append("  (none)")

    lines += ["", "private cross-package imports:"]
    for p in report.private_imports:
        lines.append(f"  {p.file}:{p.line}  {p.importer} -> {p.target} "
                     f"({', '.join(p.private)}): {p.statement}")
    if not report.private_imports:
        lines.append("  (none)")

    lines += ["", "unit -> unit import edges (inner: only imports inside functions):"]
    for a, targets in report.edges.items():
        lines.append(f"  {a} -> " + ", ".join(
            b + (" (inner)" if kind == "inner" else "") for b, kind in targets.items()))

    lines += ["", "import cycles between units (all imports):"]
    for comp in report.cycles:
        lines.append(f"  {{{', '.join(comp)}}}: {'; '.join(_cycle_edges(report, comp))}")
    if not report.cycles:
        lines.append("  (none)")
    lines += ["", "import cycles between units (module-level imports only):"]
    for comp in report.cycles_module_level:
        lines.append(f"  {{{', '.join(comp)}}}")
    if not report.cycles_module_level:
        lines.append("  (none)")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", type=Path, default=DEFAULT_ROOT,
                        help="the package folder (default: src/flexcontact)")
    parser.add_argument("--max-lines", type=int, default=80,
                        help="a function longer than this is listed (default 80)")
    parser.add_argument("--json", type=Path, metavar="PATH", help="also write the report as JSON")
    args = parser.parse_args(argv)
    if not (args.root / "__init__.py").is_file():
        parser.error(f"{args.root} is not a package folder")
    report = analyse(args.root, args.max_lines)
    print(format_report(report))
    if args.json:
        args.json.write_text(json.dumps(report.to_dict(), indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
