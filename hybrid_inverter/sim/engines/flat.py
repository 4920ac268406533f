"""The step of :mod:`hybrid_inverter.core.step` as straight-line code, for the numba engine.

numba compiles the step's pieces (the law, the plant, the metrics, the layers' hooks) as
functions it inlines at their call sites, and its inlining types each callee again at
every one: most of a kernel's compilation.  Here the one step definition is run once on
symbols instead of numbers (:class:`Sym`: each operation it does on them is written down
as one line of Python) and the result, every read of a row, every operation and every
write in the order the step does them, is one function of a few hundred lines with no call
in it but numba's own primitives, which numba types once.  An expression the step computes
again on the same symbols and constants (a symbol is assigned once) is the symbol already
computed, and a read of a row is reused until a write to its array may change it (a write
to the same row, or any write at a computed row, such as the delay's ring): the same
numbers, a third fewer lines for three inverters, a fifth less compilation, and a fifth
less run time there (LLVM did not merge those reads itself).  A ring's read at a row that
differs between lanes (the delay's sigma_{k-d}) kept LLVM from vectorizing the loop over
lanes; where nothing before it in the function wrote the ring, it is read in a short loop
of its own before that loop (``fn.pre``), and the ring's write, where nothing after it
reads or writes the ring, in one after it (``fn.post``), through scratch rows ``G``
(:meth:`_Tape.ring_get`, :meth:`_Tape.ring_set`).

The function computes what the step computes, operation for operation: the step's control
flow depends only on the layout (never on a value: the JAX engines trace it the same way),
and every operation on a value is kept, with its operands' types (a constant keeps its
Python or NumPy type: numba types it as it would the step's own constant; a NumPy scalar
on the left of an operator defers to the symbol's reflected operator, so ``np.float64(2)
* x`` is written ``c0 * x``).  What the step cannot be traced through (a branch on a value,
a value used as a Python number or index, a call the tracer does not know, a NumPy
function applied to a value: the step uses ``ops``) raises :class:`TraceError` or
TypeError.  One thing the tracer cannot see: an operation between two constants is
Python's, at trace time (as in the code that builds the step), not numba's: float
arithmetic is the same IEEE arithmetic, but integers do not wrap at 64 bits and NumPy 2
keeps unsigned types where numba would promote them, so the step computes with values,
not with constants alone (no step code does today).  ``tests/test_flat.py`` runs the
traced function on every load, law variant and layer against the step on NumPy rows, bit
for bit; ``tests/test_golden.py`` holds the compiled kernel to numbers recorded before the
tracer, bit for bit.
"""

from __future__ import annotations

import operator
import re

import numpy as np

from ...core.step import Ops, make_step

__all__ = ["TraceError", "Sym", "trace_step"]


class TraceError(TypeError):
    """The step did something with a value that straight-line code cannot record (a branch
    on it, a conversion to a Python number, a call the tracer does not know)."""


class _Tape:
    """The lines of one function being written, and the constants it refers to."""

    def __init__(self):
        self.lines: list[str] = []
        self.names: dict[str, object] = {}
        self.n = 0
        # what is already computed: an expression's text (its operands are symbols, each
        # assigned once, and constants) -> its symbol; a read of a row is kept until a
        # write to its array might change it (:meth:`store`)
        self.known: dict[str, Sym] = {}
        self.reads: dict[str, dict[str, int | None]] = {}  # array -> read -> its row
        self.consts: dict[tuple, str] = {}
        # for the rings (:meth:`ring_get`, :meth:`ring_set`): each symbol's line, the
        # symbols it uses and whether it is known at the function's start (computed from
        # K, j, kk, constants and rows not written before it); the rows written so far
        # (None: a computed one); every memory access in order; the hoisted ring reads
        # and the ring writes that may be deferred
        self.defs: dict[str, tuple[int, tuple[str, ...]]] = {}
        self.early: dict[str, bool] = {"j": True, "kk": True}
        self.only_k: dict[str, bool] = {"j": True, "kk": True}
        self.written: dict[str, set] = {}
        self.accesses: list[tuple[str, str, int | None]] = []
        self.gathers: list[tuple[str, str]] = []  # (index symbol, G row text)
        self.scatters: list[dict] = []

    def value(self, expr: str, array: str | None = None, row: int | None = None) -> Sym:
        """The symbol of ``expr``: the one already computed where the same text was, else
        a new line (``array``: the expression reads that array, at the literal ``row``, or
        None: a computed one)."""
        if expr in self.known:
            return self.known[expr]
        name = f"t{self.n}"
        self.n += 1
        self.lines.append(f"    {name} = {expr}")
        sym = self.known[expr] = Sym(self, name)
        uses = tuple(_SYMBOL.findall(expr))
        self.defs[name] = (len(self.lines) - 1, uses)
        early = all(self.early[u] for u in uses)
        only_k = all(self.only_k[u] for u in uses)
        if array is not None:
            self.reads.setdefault(array, {})[expr] = row
            self.accesses.append(("read", array, row))
            done = self.written.get(array, set())
            early = early and row is not None and row not in done and None not in done
            only_k = only_k and array == "K"
        self.early[name], self.only_k[name] = early, only_k
        return sym

    def store(self, array: str, target: str, row: int | None, value: str) -> None:
        """``target = value``, a write to ``array`` at the literal ``row`` (None: a computed
        one).  Forgets the reads of ``array`` it may change: those of the same row, and
        those at a computed row (a write at a computed row: every read of the array)."""
        self._forget(array, row)
        self.accesses.append(("store", array, row))
        self.line(f"{target} = {value}")

    def _forget(self, array: str, row: int | None) -> None:
        reads = self.reads.get(array, {})
        for expr in [e for e, r in reads.items() if row is None or r is None or r == row]:
            del reads[expr], self.known[expr]
        self.written.setdefault(array, set()).add(row)

    def cone(self, names) -> list[str]:
        """The lines that compute the symbols ``names`` (and what they use), in order."""
        todo, seen = [n for n in names if n in self.defs], set()
        while todo:
            name = todo.pop()
            if name not in seen:
                seen.add(name)
                todo.extend(u for u in self.defs[name][1] if u in self.defs)
        return [self.lines[self.defs[n][0]] for n in sorted(seen, key=lambda n: self.defs[n][0])]

    def ring_get(self, X, first: int, size: int, pos, j):
        """Row ``first + pos`` of the ring ``first .. first + size - 1`` of ``X``.  Where
        ``pos`` is known at the function's start and nothing wrote the ring (or a computed
        row) before, the read is hoisted: :func:`_render`'s ``pre`` function reads it
        into a row of ``G`` before the lane loop, and this line reads that row (a read at
        a row that differs between lanes keeps LLVM from vectorizing the lane loop)."""
        index = first + pos
        name = index.name if isinstance(index, Sym) else None
        done = self.written.get(X.name, set())
        if (X.name != "X" or name is None or not self.early[name] or None in done
                or any(first <= r < first + size for r in done)):
            return X[index, j]  # (G holds float64 rows of X only)
        row = f"G[{len(self.gathers)}, j]"
        self.gathers.append((name, row))
        got = self.value(row)
        # a row of X read into G by pre: not itself known at the start (pre computes every
        # hoisted read's row before it reads any, so a row may not depend on one)
        self.early[got.name] = self.only_k[got.name] = False
        return got

    def ring_set(self, X, first: int, size: int, pos, j, value) -> None:
        """``X[first + pos, j] = value`` (``pos`` one for all lanes), or, where nothing
        after it in the function reads or writes the ring (or a computed row of ``X``) and
        ``pos`` depends on K and kk alone, ``value`` into a row of ``G`` that ``post``
        writes into the ring after the lane loop (:func:`_ring_writes` decides at the end)."""
        index = first + pos
        name = index.name if isinstance(index, Sym) else str(index)
        self._forget(X.name, None)  # as if written here (the reads it may change)
        self.scatters.append({"line": len(self.lines), "index": name, "first": first,
                              "size": size, "array": X.name, "value": self.operand(value),
                              "access": len(self.accesses),
                              "fixed": isinstance(index, Sym) and not self.only_k[name]})
        self.accesses.append(("ring", X.name, None))
        self.lines.append(None)  # filled in by :func:`_ring_writes`

    def line(self, text: str) -> None:
        self.lines.append(f"    {text}")

    def operand(self, v) -> str:
        """``v`` as an operand in the code: a symbol's name, a Python int or bool as a
        literal, anything else a constant of the function's (its type kept)."""
        if isinstance(v, Sym):
            if v.tape is not self:
                raise TraceError("a value of another trace")
            return v.name
        if isinstance(v, bool):
            return "True" if v else "False"
        if type(v) is int:
            return f"({v})" if v < 0 else str(v)
        if isinstance(v, (float, np.generic)):
            return self.constant(v)
        raise TraceError(f"the step used a {type(v).__name__} as a value")

    def constant(self, v) -> str:
        """A name for the constant ``v``: one per type and bit pattern."""
        key = (type(v), np.asarray(v).tobytes())
        if key not in self.consts:
            name = self.consts[key] = f"c{len(self.names)}"
            self.names[name] = v
        return self.consts[key]

    def call(self, fn: str, *args) -> Sym:
        return self.value(f"{fn}({', '.join(self.operand(a) for a in args)})")


def _binary(op: str):
    def forward(a, b):
        return a.tape.value(f"{a.tape.operand(a)} {op} {a.tape.operand(b)}")

    def backward(a, b):
        return a.tape.value(f"{a.tape.operand(b)} {op} {a.tape.operand(a)}")

    return forward, backward


def _unary(op: str):
    def apply(a):
        return a.tape.value(f"{op}{a.tape.operand(a)}")

    return apply


class Sym:
    """A value of the step being traced: every operation on it is a line of the function
    (:class:`_Tape`), and its result another symbol."""

    __slots__ = ("tape", "name")
    #: NumPy defers to it: ``np.float64(2.0) * sym`` is ``sym.__rmul__`` (written as the
    #: operator numba would compile), and a ufunc applied to it is a TypeError
    __array_ufunc__ = None

    def __init__(self, tape: _Tape, name: str):
        self.tape, self.name = tape, name

    __add__, __radd__ = _binary("+")
    __sub__, __rsub__ = _binary("-")
    __mul__, __rmul__ = _binary("*")
    __truediv__, __rtruediv__ = _binary("/")
    __floordiv__, __rfloordiv__ = _binary("//")
    __mod__, __rmod__ = _binary("%")
    __pow__, __rpow__ = _binary("**")
    __and__, __rand__ = _binary("&")
    __or__, __ror__ = _binary("|")
    __xor__, __rxor__ = _binary("^")
    __lshift__, __rlshift__ = _binary("<<")
    __rshift__, __rrshift__ = _binary(">>")
    __lt__ = _binary("<")[0]
    __le__ = _binary("<=")[0]
    __gt__ = _binary(">")[0]
    __ge__ = _binary(">=")[0]
    __eq__ = _binary("==")[0]
    __ne__ = _binary("!=")[0]
    __neg__ = _unary("-")
    __pos__ = _unary("+")
    __invert__ = _unary("~")
    __hash__ = object.__hash__

    def __abs__(self):
        return self.tape.call("abs", self)

    def __bool__(self):
        raise TraceError("the step branched on a value (only its layout may decide)")

    def __index__(self):
        raise TraceError("the step used a value as a Python index")

    def __float__(self):
        raise TraceError("the step used a value as a Python number")

    __int__ = __complex__ = __float__


_SYMBOL = re.compile(r"\bt\d+\b")


class _SymRows:
    """``K``, ``X`` or ``E`` of the traced step: ``rows[r, j]`` reads (a line ``t =
    X[r, j]``), ``rows[r, j] = v`` writes, in the order the step does."""

    __slots__ = ("tape", "name")

    def __init__(self, tape: _Tape, name: str):
        self.tape, self.name = tape, name

    def _index(self, index) -> tuple[str, int | None]:
        """The text of ``rows[r, j]`` and its row: ``r`` where it is a literal, else None."""
        r, j = index
        text = f"{self.name}[{self.tape.operand(r)}, {self.tape.operand(j)}]"
        return text, (int(r) if isinstance(r, (int, np.integer)) else None)

    def __getitem__(self, index):
        text, row = self._index(index)
        return self.tape.value(text, self.name, row)

    def __setitem__(self, index, value):
        target, row = self._index(index)
        self.tape.store(self.name, target, row, self.tape.operand(value))


def _ops(tape: _Tape, select) -> Ops:
    def f(name):
        return lambda *args: tape.call(name, *args)

    def ring_get(X, first, size, pos, j):  # row first + pos of the block, as numba's was
        return tape.ring_get(X, first, size, pos, j)

    def ring_set(X, first, size, pos, j, value):
        tape.ring_set(X, first, size, pos, j, value)

    tape.names.update(select=select, np=np, not_=operator.not_)
    return Ops(where=f("select"), abs=f("abs"), sqrt=f("np.sqrt"), minimum=f("min"),
               maximum=f("max"), not_=f("not_"), log=f("np.log"), cos=f("np.cos"),
               sin=f("np.sin"), u64=f("np.uint64"), f64=f("np.float64"), i64=f("np.int64"),
               rem=lambda a, b: tape.value(f"{tape.operand(a)} % {tape.operand(b)}"),
               ring_get=ring_get, ring_set=ring_set)


def _ring_writes(tape: _Tape) -> None:
    """Fill in the ring writes' lines: each deferred to ``post`` (its value into a row of
    ``G`` here) where nothing after it reads or writes its ring or a computed row of its
    array (a deferred write after it does not count: ``post`` keeps their order) and its
    row depends on K and kk alone; else written in place."""
    later_ok = True  # every ring write after this one was deferred
    for w in reversed(tape.scatters):
        lo, hi = w["first"], w["first"] + w["size"]
        after = tape.accesses[w["access"] + 1:]  # (a later ring write: deferred too)
        clash = any(kind != "ring" and a == w["array"] and (r is None or lo <= r < hi)
                    for kind, a, r in after)
        w["deferred"] = later_ok and not clash and not w["fixed"]
        later_ok = later_ok and w["deferred"]
    n = len(tape.gathers)
    for i, w in enumerate(w for w in tape.scatters if w["deferred"]):
        w["row"] = f"G[{n + i}, j]"
    for w in tape.scatters:
        target = w["row"] if w["deferred"] else f"{w['array']}[{w['index']}, j]"
        tape.lines[w["line"]] = f"    {target} = {w['value']}"


def _function(name: str, layout, fn, select, window: bool):
    """``fn`` (``advance`` or ``control`` of :func:`make_step` on the tracer's ops, picked
    by ``fn(step)``) written out as the source of one function ``name(K, X, E, G, j, kk)``,
    with ``pre`` and ``post`` (the hoisted ring reads and the deferred ring writes, each
    its own loop over the lanes: :meth:`_Tape.ring_get`; None where there are none), the
    rows of ``G`` they use and the namespace; None where the step has no such function."""
    tape = _Tape()
    step = make_step(layout, _ops(tape, select), window)
    body = fn(step)
    if body is None:
        return None
    body(_SymRows(tape, "K"), _SymRows(tape, "X"), _SymRows(tape, "E"), Sym(tape, "j"),
         Sym(tape, "kk"))
    return _render(tape, name) + (tape.names,)


def _render(tape: _Tape, name: str):
    """The sources of ``name``, ``name_pre`` and ``name_post`` (None where empty) written
    on ``tape``, and the rows of ``G`` they use."""
    _ring_writes(tape)
    head = "(K, X, E, G, j, kk):"
    main = [f"def {name}{head}"] + (tape.lines or ["    pass"])
    pre = post = None
    if tape.gathers:
        pre = ([f"def {name}_pre{head}"] + tape.cone([i for i, _ in tape.gathers])
               + [f"    {row} = X[{i}, j]" for i, row in tape.gathers])
    deferred = [w for w in tape.scatters if w["deferred"]]
    if deferred:
        post = ([f"def {name}_post{head}"]
                + tape.cone([w["index"] for w in deferred])
                + [f"    {w['array']}[{w['index']}, j] = {w['row']}" for w in deferred])
    sources = tuple(None if lines is None else "\n".join(lines) + "\n"
                    for lines in (main, pre, post))
    return sources, len(tape.gathers) + len(deferred)


def trace_step(layout, window: bool, select):
    """``(advance, control)`` of :func:`hybrid_inverter.core.step.make_step` for ``layout``
    as plain Python functions of straight-line code ``fn(K, X, E, G, j, kk)`` (``control``
    None where the layout has no control hook), ``select`` the ``where`` they call (numba's
    select intrinsic).  Each has its source in ``fn.source``, and ``fn.pre`` and ``fn.post``
    (None, or functions of the same arguments) to run over every lane before and after it,
    with ``fn.g_rows`` rows of scratch ``G`` between them (the ring's hoisted reads and
    deferred writes: :meth:`_Tape.ring_get`)."""
    out = []
    for name, pick in (("advance", operator.itemgetter(0)), ("control", operator.itemgetter(1))):
        made = _function(name, layout, pick, select, window)
        if made is None:
            out.append(None)
            continue
        sources, g_rows, namespace = made
        fns = []
        for part, source in zip((name, f"{name}_pre", f"{name}_post"), sources, strict=True):
            if source is None:
                fns.append(None)
                continue
            code = compile(source, f"<{part} of layout {layout.key}, window {int(window)}>",
                           "exec")
            exec(code, namespace)
            fns.append(namespace[part])
            fns[-1].source = source
        fn, fn.pre, fn.post = fns
        fn.g_rows = g_rows
        out.append(fn)
    return tuple(out)
