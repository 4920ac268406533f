"""The numba engine's straight-line step (sim.engines.flat): the one step definition traced
into plain code computes what the step computes, operation for operation, on every load,
law variant and layer; what cannot be traced is an error, not a different program."""

import re

import numpy as np
import pytest

from hybrid_inverter import Params
from hybrid_inverter.core.step import E_ROWS, NUMPY_OPS, Rows, make_step
from hybrid_inverter.sim import program
from hybrid_inverter.sim.engines import flat

P = dict(t_end=2e-3)
CASES = {
    "paper": {},
    "RL, delay 2, dwell 3": dict(load="RL", L_o=0.02, delay=2, dwell=3),
    "RLC, hysteresis, noise": dict(load="RLC", hysteresis=0.5, noise_v=0.1),
    "rectifier_ls, feedforward": dict(load="rectifier_ls", controller="feedforward"),
    "estimator, noise": dict(estimator="on", noise_v=0.2, noise_i=0.1),
    "droop": dict(k_p=0.01, k_q=0.02),
    "3 inverters, centralised": dict(n_inverters=3, r_L=0.1, coordination="centralised"),
    "2 inverters, lines, droop": dict(n_inverters=2, R_line=0.1, L_line=1e-4, k_p=0.01),
    "harmonic sources": dict(load="rectifier", delay=1),
}


def _run_reference(layout, prog, window, steps):
    """The step on NumPy rows (one system per column), sample by sample."""
    advance, control = make_step(layout, NUMPY_OPS, window)
    K, X, E = Rows(prog.K), Rows([r.copy() for r in prog.X]), Rows(prog.E.copy())
    M = int(prog.M.max())
    for k in range(steps):
        if control is not None and k % M == 0 and k > 0:
            control(K, X, E, None, np.full(prog.n, k))
        advance(K, X, E, None, np.full(prog.n, k))
    return np.array(X.rows), np.array(E.rows)


def _call(fn, K, X, E, G, k):
    """A traced function as the kernel calls it: its ``pre`` over every lane, then itself,
    then its ``post`` (the ring's hoisted reads and deferred writes)."""
    for part in (fn.pre, fn, fn.post):
        if part is not None:
            for j in range(X.shape[1]):
                part(K, X, E, G, j, k)


def _run_traced(layout, prog, window, steps):
    """The traced functions run by Python on scalars, lane by lane as the kernel runs them
    (np.where for the select the kernel's code calls)."""
    advance, control = flat.trace_step(layout, window, np.where)
    K, X, E = prog.K, prog.X.copy(), prog.E.copy()
    G = np.full((max(1, advance.g_rows, control.g_rows if control else 0), prog.n), np.nan)
    M = int(prog.M.max())
    for k in range(steps):
        if control is not None and k % M == 0 and k > 0:
            _call(control, K, X, E, G, k)
        _call(advance, K, X, E, G, k)
    return X, E


@pytest.mark.parametrize("name", list(CASES))
def test_the_traced_step_computes_what_the_step_computes_bit_for_bit(name):
    params = Params.create(**P, **CASES[name], R=[20.0, 60.0])
    prog = program.build(params)
    for window in (True, False):
        with np.errstate(all="ignore"):
            want = _run_reference(prog.layout, prog, window, 120)
            got = _run_traced(prog.layout, prog, window, 120)
        for a, b, what in zip(got, want, ("X", "E"), strict=True):
            np.testing.assert_array_equal(a, b, err_msg=f"{name}, window {window}: {what}")


def test_the_traced_step_stops_a_droop_that_leaves_its_range_as_the_step_does():
    """Two inverters with lines under a droop gain that drives the second system out of
    range at sample 880: the stop writes E[end] in the first inverter's control and the
    second's reads it again (a read the tracer must not reuse across that write)."""
    params = Params.create(t_end=2e-3, n_inverters=2, R_line=0.1, L_line=1e-4,
                           k_p=[0.01, 1000.0], f_droop=5e4)
    prog = program.build(params)
    with np.errstate(all="ignore"):
        want = _run_reference(prog.layout, prog, True, 1000)
        got = _run_traced(prog.layout, prog, True, 1000)
    assert want[1][E_ROWS.index("n_stop")][1] < 1000  # it stopped
    for a, b, what in zip(got, want, ("X", "E"), strict=True):
        np.testing.assert_array_equal(a, b, err_msg=what)


def test_the_traced_step_is_straight_line_code():
    prog = program.build(Params.create(**P, n_inverters=2, k_p=0.01))
    advance, control = flat.trace_step(prog.layout, True, np.where)
    for fn in (advance, control):
        body = fn.source.splitlines()[1:]
        assert body and all(line.startswith("    ") and " = " in line for line in body)
        assert not any(word in fn.source for word in ("if ", "for ", "while ", "return"))


def test_a_step_that_branches_on_a_value_or_uses_an_unknown_one_is_refused():
    tape = flat._Tape()
    x = flat.Sym(tape, "x")
    with pytest.raises(flat.TraceError, match="branched on a value"):
        if x > 0.0:
            pass
    with pytest.raises(flat.TraceError, match="as a Python index"):
        [1.0, 2.0][x]
    with pytest.raises(flat.TraceError, match="used a str as a value"):
        x + "1"
    with pytest.raises(flat.TraceError, match="another trace"):
        x + flat.Sym(flat._Tape(), "y")


def test_constants_keep_their_types_and_non_finite_values():
    tape = flat._Tape()
    x = flat.Sym(tape, "x")
    y = (x * np.uint64(3)) + float("inf") - (-2) + np.float64(0.5)
    assert isinstance(y, flat.Sym)
    code = "\n".join(tape.lines)
    assert "(-2)" in code
    consts = {v for v in tape.names.values()}
    assert any(type(v) is np.uint64 for v in consts)
    assert any(isinstance(v, float) and np.isinf(v) for v in consts)
    # a NumPy scalar on the left is the operator numba compiles, not a NumPy function
    # (np.power and np.subtract type and round differently from ** and -)
    n = len(tape.lines)
    w = np.float64(1.1) ** x
    v = np.uint64(7) - x
    c = np.float64(1.0) < x  # reflected: x > c
    assert all(isinstance(t, flat.Sym) for t in (w, v, c))
    exprs = [line.split(" = ", 1)[1] for line in tape.lines[n:]]
    for expr, pattern in zip(exprs, (r"c\d+ \*\* x", r"c\d+ - x", r"x > c\d+"), strict=True):
        assert re.fullmatch(pattern, expr), expr
    with pytest.raises(TypeError):
        np.sqrt(x)  # a NumPy function on a value: the step uses ops.sqrt
    with pytest.raises(flat.TraceError, match="as a Python number"):
        float(x)


def _traced(body):
    """``body(X, E, j)`` traced into a function ``f(X, E, j)`` (the tracer's tape, by hand):
    the function and its lines."""
    tape = flat._Tape()
    body(flat._SymRows(tape, "X"), flat._SymRows(tape, "E"), flat.Sym(tape, "j"))
    source = "def f(X, E, j):\n" + "\n".join(tape.lines) + "\n"
    namespace = dict(tape.names)
    exec(compile(source, "<test>", "exec"), namespace)
    return namespace["f"], tape.lines


def test_a_value_is_computed_once_and_a_read_is_kept_only_until_a_write_may_change_it():
    def body(X, E, j):
        a = X[0, j] * X[1, j]
        b = X[2, j]                            # row 2 read ...
        X[2, j] = a + X[0, j] * X[1, j] + b    # (the same product: computed once) ... written
        X[3, j] = X[2, j] + 1.0                # ... so read again
        c = X[E[0, j], j]                      # a read at a computed row
        X[8, j] = c + 2.0                      # a write at a literal row, maybe that one:
        X[9, j] = X[E[0, j], j] + X[0, j]      # read again (row 0, never written, is kept)
        X[E[0, j], j] = X[0, j] - 0.0          # a write at a computed row: all forgotten
        X[5, j] = X[0, j] + X[1, j] + (-0.0)   # so rows 0 and 1 are read again
        X[6, j] = X[1, j] * X[1, j]
        X[7, j] = X[4, j] + (-0.0)             # -0.0 and 0.0: two constants (-0 + -0 = -0)
        X[10, j] = X[4, j] + np.int64(0)       # np.int64(0) and 0.0: two constants (the
        X[11, j] = X[4, j] + 0.0               # same bytes, not the same type)
        E[1, j] = E[0, j] + 1                  # E[0] kept: the writes were to X

    f, lines = _traced(body)
    count = {text: sum(f" = {text}" in ln for ln in lines)
             for text in ("X[0, j]", "X[1, j]", "X[2, j]", "E[0, j]")}
    assert count == {"X[0, j]": 2, "X[1, j]": 2, "X[2, j]": 2, "E[0, j]": 1}
    assert sum(bool(re.search(r" = X\[t\d+, j\]$", ln)) for ln in lines) == 2
    assert sum(" * " in ln for ln in lines) == 2  # X[0] * X[1] once, X[1] * X[1] once
    defined = dict(ln.strip().split(" = ", 1) for ln in lines)  # name or target -> expr
    c10, c11 = (defined[defined[f"X[{r}, j]"]].split(" + ")[1] for r in (10, 11))
    assert {type(f.__globals__[c10]), type(f.__globals__[c11])} == {np.int64, float}
    for row in (0, 1, 2, 3, 8, 12):  # the computed row: each row read before it, and none
        X = np.array([[3.0], [5.0], [0.5], [0.0], [-0.0], [0.0], [0.0], [0.0], [7.0],
                      [0.0], [0.0], [0.0], [0.0]])
        E = np.array([[row], [0]])
        want = X.copy()
        want[2] = want[0] * want[1] + want[0] * want[1] + want[2]
        want[3] = want[2] + 1.0
        want[8] = want[row] + 2.0
        want[9] = want[row] + want[0]
        want[row] = want[0] - 0.0
        want[5] = want[0] + want[1] + (-0.0)
        want[6] = want[1] * want[1]
        want[7] = want[4] + (-0.0)
        want[10] = want[4] + np.int64(0)
        want[11] = want[4] + 0.0
        f(X, E, 0)
        assert X.tobytes() == want.tobytes(), (row, X.ravel(), want.ravel())  # signs too
        assert E[1, 0] == row + 1


def _traced_ring(body):
    """``body(K, X, E, j, kk)`` traced (with the tape's ring operations) and rendered as
    the kernel runs it: ``(run, sources)``, ``run(K, X, E, kk)`` calling pre, the function
    and post over every lane."""
    tape = flat._Tape()
    tape.names["np"] = np
    body(flat._SymRows(tape, "K"), flat._SymRows(tape, "X"), flat._SymRows(tape, "E"),
         flat.Sym(tape, "j"), flat.Sym(tape, "kk"), tape)
    sources, g_rows = flat._render(tape, "f")
    fns = []
    for part, source in zip(("f", "f_pre", "f_post"), sources, strict=True):
        namespace = dict(tape.names)
        if source is not None:
            exec(compile(source, "<test>", "exec"), namespace)
        fns.append(namespace.get(part))

    def run(K, X, E, kk):
        G = np.full((max(1, g_rows), X.shape[1]), np.nan)
        for fn in (fns[1], fns[0], fns[2]):
            if fn is not None:
                for j in range(X.shape[1]):
                    fn(K, X, E, G, j, kk)

    return run, dict(zip(("main", "pre", "post"), sources, strict=True))


def _ring_case(before_read, after_write, pos_from_x=False, write_pos_from_x=False):
    """A ring of 3 rows (X rows 2..4): sigma = X[0] * 2 goes to slot kk % 3, the slot
    (kk - d) % 3 is read into X[1] (d from K, or with ``pos_from_x`` from X[5] written just
    before); with ``before_read`` a write to ring row 3 comes first, with ``after_write``
    row 4 is read after the ring's write, with ``write_pos_from_x`` the write's slot is
    (kk + X[5]) % 3."""
    def body(K, X, E, j, kk, tape):
        if before_read:
            X[3, j] = X[0, j] + 1.0
        if pos_from_x:
            X[5, j] = X[5, j] * 1.0
        d = X[5, j] if pos_from_x else K[0, j]
        got = tape.ring_get(X, 2, 3, (kk - tape.call("np.int64", d) + 3) % 3, j)
        X[1, j] = got
        at = (kk + tape.call("np.int64", X[5, j])) % 3 if write_pos_from_x else kk % 3
        tape.ring_set(X, 2, 3, at, j, X[0, j] * 2.0)
        if after_write:
            X[6, j] = X[4, j] + 0.0

    def reference(K, X, kk):
        for j in range(X.shape[1]):
            if before_read:
                X[3, j] = X[0, j] + 1.0
            if pos_from_x:
                X[5, j] = X[5, j] * 1.0
            d = X[5, j] if pos_from_x else K[0, j]
            X[1, j] = X[2 + (kk - int(d) + 3) % 3, j]
            at = (kk + int(X[5, j])) % 3 if write_pos_from_x else kk % 3
            X[2 + at, j] = X[0, j] * 2.0
            if after_write:
                X[6, j] = X[4, j] + 0.0

    return body, reference


@pytest.mark.parametrize("before_read, after_write, pos_from_x, write_pos_from_x", [
    (False, False, False, False), (True, False, False, False), (False, True, False, False),
    (False, False, True, False), (False, False, False, True)])
def test_ring_reads_are_hoisted_and_writes_deferred_only_where_nothing_sees_it(
        before_read, after_write, pos_from_x, write_pos_from_x):
    # a read of the ring at a row that differs between lanes keeps LLVM from vectorizing
    # the loop over lanes: it is read into G before that loop where nothing in the
    # function wrote the ring before it and its row is known at the start; the ring's
    # write goes to G and after the loop where nothing after it reads or writes the ring
    # and its row depends on K and kk alone.  Either way, the same numbers.
    body, reference = _ring_case(before_read, after_write, pos_from_x, write_pos_from_x)
    run, src = _traced_ring(body)
    hoisted = not before_read and not pos_from_x
    deferred = not after_write and not write_pos_from_x
    assert (src["pre"] is not None and "G[0, j] = X[" in src["pre"]) == hoisted
    assert bool(re.search(r"= X\[t\d+, j\]", src["main"])) == (not hoisted)
    assert (src["post"] is not None) == deferred
    assert bool(re.search(r"X\[t\d+, j\] = ", src["main"])) == (not deferred)
    rng = np.random.default_rng(3)
    K = np.array([[0.0, 1.0, 2.0, 3.0]])
    X = rng.normal(size=(7, 4))
    X[5] = [0.0, 1.0, 2.0, 3.0] if not write_pos_from_x else [1.0, 0.0, 2.0, 1.0]
    want = X.copy()
    for kk in range(7):
        run(K, X, None, kk)
        reference(K, want, kk)
        assert X.tobytes() == want.tobytes(), kk


def test_a_ring_row_that_depends_on_a_hoisted_read_is_read_in_place():
    # pre computes the rows of all its reads first: a read whose row is another hoisted
    # read's value would see G before pre filled it (a reviewer's case); and a ring of E
    # (int64) is not read through G (float64)
    def body(K, X, E, j, kk, tape):
        a = tape.ring_get(X, 2, 3, kk % 3, j)
        X[1, j] = tape.ring_get(X, 5, 3, tape.call("np.int64", a) % 3, j)
        X[0, j] = tape.call("np.float64", tape.ring_get(E, 0, 2, kk % 2, j))

    run, src = _traced_ring(body)
    assert src["pre"].count("G[") == 1  # the first read only
    X = np.array([[0.0, 0.0], [0.0, 0.0], [4.0, 1.0], [0.0, 2.0], [5.0, 0.0],
                  [11.0, 21.0], [12.0, 22.0], [13.0, 23.0]])
    E = np.array([[7, 8], [9, 10]])
    want = X.copy()
    for j in range(2):
        want[1, j] = want[5 + int(want[2 + 0, j]) % 3, j]
        want[0, j] = float(E[0, j])
    run(None, X, E, 0)
    assert X.tobytes() == want.tobytes()
