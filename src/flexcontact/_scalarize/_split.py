"""Cut the emitted C functions into parts that compile in parallel.

The C compiler spends most of its time on the step's one large function (register
allocation grows with it), and compiles one function on one core. ``split_source``
cuts each large function of an emitted source into consecutive parts, each a function
of its own in a translation unit of its own, so that ``build`` compiles them on
several cores at once. The original function calls its parts in order; the variables
that one part defines (or assigns) and a later one reads pass through a struct on the
caller's stack. The cut falls between top-level statements only (never inside a loop
or a branch), where the fewest variables cross it.

The program is the same: every statement is kept as it was, in the same order; only
the variables that cross a cut are stored and loaded (no arithmetic), so the results
are the same bit for bit. The text it reads is the emitter's own (``_emit_jaxpr``): a
function ``void NAME(const double *restrict in, double *restrict out)`` whose body is
indented by two spaces per level, with scalar variables named by one letter and a
number. A function that declares C arrays (a scan's rows, ``xs``/``ys`` and a number) is
never cut: only scalars pass through the struct.
"""

from __future__ import annotations

import re

_HEAD = re.compile(r"^void (\w+)\(const double \*restrict in, double \*restrict out\)\n\{\n",
                   re.MULTILINE)
_IDENT = re.compile(r"\b[vcnbi]\d+\b")
_DECL = re.compile(r"^  (const )?([a-z0-9_]+) ([vcnbi]\d+) = ")
_ASSIGN = re.compile(r"^\s+([vcnbi]\d+) = ")
_ARRAY = re.compile(r"^\s+(const )?[a-z0-9_]+ \w+\[\d+\]")  # a C array declared

#: A function is cut only where each part keeps at least this many lines (a part costs
#: a compiler process, and a header parsed again).
MIN_PART_LINES = 1500


def _segments(body: list[str]) -> list[tuple[int, int]]:
    """(start, end) line ranges of the top-level statements of ``body`` (a block, from
    its opening line to its closing brace, is one segment)."""
    segs, start, depth = [], None, 0
    for k, line in enumerate(body):
        if depth == 0:
            start = k
        stripped = line.split("/*@")[0].strip()  # without a source tag (``source_tags``)
        opens = stripped.endswith("{")
        closes = stripped.startswith("}")
        if closes and not opens:
            depth -= 1
        elif opens and not closes:
            depth += 1
        if depth == 0:
            segs.append((start, k + 1))
    if depth != 0:
        raise ValueError("unbalanced braces in an emitted function")
    return segs


def _cuts(body: list[str], segs, parts: int) -> list[int]:
    """Line indices where the body is cut: near equal shares, each at the top-level
    boundary (within a fifth of a share of the ideal point) that fewest variables cross."""
    n = len(body)
    first_def, last_use = {}, {}
    for k, line in enumerate(body):
        for name in _IDENT.findall(line):
            first_def.setdefault(name, k)
            last_use[name] = k
    # crossing[b]: variables first seen before line b and used at b or later
    delta = [0] * (n + 1)
    for name, k in first_def.items():
        if last_use[name] > k:
            delta[k + 1] += 1
            delta[last_use[name] + 1] -= 1
    crossing, running = [0] * (n + 1), 0
    for b in range(n + 1):
        running += delta[b]
        crossing[b] = running
    bounds = [end for _, end in segs[:-1]]
    share = n / parts
    cuts = []
    for p in range(1, parts):
        ideal = p * share
        near = [b for b in bounds if abs(b - ideal) <= share / 5 and (not cuts or b > cuts[-1])]
        if not near:
            continue
        cuts.append(min(near, key=lambda b: (crossing[b], abs(b - ideal))))
    return cuts


def _split_function(name: str, body: list[str], parts: int):
    """(the new body of ``name``: its calls of the parts, [part sources], the struct and
    the parts' declarations for the main source) or None (not cut)."""
    segs = _segments(body)
    cuts = _cuts(body, segs, parts)
    if not cuts:
        return None
    ranges = list(zip([0, *cuts], [*cuts, len(body)], strict=True))
    decl = {}  # name -> (const?, C type) of its top-level declaration
    inputs = {}  # name -> its declaration, for constants computed from ``in`` alone
    for line in body:
        m = _DECL.match(line)
        if m:
            decl[m.group(3)] = (bool(m.group(1)), m.group(2))
            if m.group(1) and len(_IDENT.findall(line.split("/*@")[0])) == 1:
                inputs[m.group(3)] = line
    used = [set(_IDENT.findall("\n".join(body[a:b]))) for a, b in ranges]
    written = []
    for a, b in ranges:
        w = set()
        for line in body[a:b]:
            m = _DECL.match(line)
            if m:
                w.add(m.group(3))
            else:
                m2 = _ASSIGN.match(line)
                if m2:
                    w.add(m2.group(1))
        written.append(w)
    struct_fields, part_srcs, seen = [], [], set()
    for p, (a, b) in enumerate(ranges):
        # read here, declared in an earlier part: loaded from the struct
        # (the inputs are read from ``in`` again)
        loads = sorted((v for v in used[p] if v in seen and v in decl), key=_order)
        later = set().union(*used[p + 1:]) if p + 1 < len(ranges) else set()
        stores = sorted((v for v in written[p] if v in later and v in decl
                         and v not in inputs), key=_order)
        for v in stores:
            if v not in struct_fields:
                struct_fields.append(v)
        head = [inputs[v] if v in inputs else
                f"  {'const ' if decl[v][0] else ''}{decl[v][1]} {v} = L->{v};" for v in loads]
        tail = [f"  L->{v} = {v};" for v in stores]
        part_srcs.append(f"void {name}__part{p}(const double *restrict in, double *restrict "
                         f"out, struct {name}__live *restrict L)\n{{\n"
                         + "\n".join(head + body[a:b] + tail) + "\n}\n")
        seen |= written[p]
    fields = "".join(f"  {decl[v][1]} {v};\n" for v in sorted(struct_fields, key=_order))
    struct = f"struct {name}__live {{\n{fields}  char unused;\n}};\n"
    protos = "".join(f"void {name}__part{p}(const double *restrict in, double *restrict out, "
                     f"struct {name}__live *restrict L);\n" for p in range(len(ranges)))
    calls = [f"  struct {name}__live L;"] + [f"  {name}__part{p}(in, out, &L);"
                                              for p in range(len(ranges))]
    return calls, [struct + src for src in part_srcs], struct + protos


def _order(v: str):
    return (v[0], int(v[1:]))


def split_source(source: str, parts: int, min_lines: int | None = None):
    """(main source, [part sources]): ``source`` with each emitted function of more than
    ``2 * min_lines`` lines (default ``MIN_PART_LINES``) cut into up to ``parts`` parts
    (about ``min_lines`` or more each).
    Each part source starts with what ``source`` has before its first emitted function
    (the ``#include`` lines and the inline functions the statements need); the main
    source declares the parts and calls them. ``parts < 2`` or no function large
    enough: (source, [])."""
    first = _HEAD.search(source)
    if parts < 2 or first is None:
        return source, []
    prelude = source[:first.start()]
    min_lines = MIN_PART_LINES if min_lines is None else min_lines
    out, pos, part_srcs = [], 0, []
    for m in _HEAD.finditer(source):
        end = source.find("\n}\n", m.end())
        body = source[m.end():end].split("\n")
        n = min(parts, len(body) // min_lines)
        # a function with C arrays (a scan's rows) is kept whole: only scalars cross a cut
        arrays = any(_ARRAY.match(line) for line in body)
        cut = _split_function(m.group(1), body, n) if n >= 2 and not arrays else None
        if cut is None:
            continue
        calls, srcs, header = cut
        out.append(source[pos:m.start()])
        out.append(header + source[m.start():m.end()] + "\n".join(calls))
        pos = end
        part_srcs += [prelude + s for s in srcs]
    out.append(source[pos:])
    return "".join(out), part_srcs



#: The head of an emitted function, scalar (``_c``) or on member vectors (``_lanes``).
_ANY_HEAD = re.compile(r'^(?:extern "C" )?void (\w+)\((?:const double \*restrict in, '
                       r'double \*restrict out|const vd \*__restrict in, vd \*__restrict out)'
                       r'\)\n\{\n', re.MULTILINE)


def separate_functions(source: str, units: int):
    """(main source, [unit sources]): the emitted functions of ``source`` (scalar or on
    member vectors) moved whole into up to ``units`` translation units, the largest
    first into the unit with the fewest lines so far; the main source keeps the rest
    (the driver) and declares them. No function is cut, so the program is the same; the
    units compile at once. Each unit starts with what ``source`` has before its first
    emitted function. Fewer than two units with a function: (source, [])."""
    heads = list(_ANY_HEAD.finditer(source))
    if units < 2 or len(heads) < 2:
        return source, []
    prelude = source[:heads[0].start()]
    spans = []
    for m in heads:
        end = source.index("\n}\n", m.end()) + 3
        spans.append((m.start(), end, source[m.start():m.end()].rstrip("\n{").rstrip()))
    bins: list[list] = [[] for _ in range(units)]
    sizes = [0] * units
    for start, end, _head in sorted(spans, key=lambda s: s[0] - s[1]):  # largest first
        k = sizes.index(min(sizes))
        bins[k].append((start, end))
        sizes[k] += source.count("\n", start, end)
    bins = [sorted(b) for b in bins if b]
    if len(bins) < 2:
        return source, []
    main, pos = [], 0
    for start, end, head in spans:
        main.append(source[pos:start] + head + ";\n")
        pos = end
    main.append(source[pos:])
    return "".join(main), [prelude + "".join(source[a:b] for a, b in unit) for unit in bins]
