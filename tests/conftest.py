"""Shared test settings: named tolerances, and the paper's Table I."""

import os
import sys

os.environ.setdefault("CI", "1")  # no progress bars in test output

import hybrid_inverter  # noqa: E402,F401  (turns on float64 first)

#: Identities that hold to rounding on O(1)-scaled quantities.
RTOL_IDENTITY = 1e-12
#: Agreement of two float64 implementations of the same exponential.
RTOL_EXPM = 1e-12
#: Agreement of the exact ZOH with a DOP853 integration at rtol 1e-13.
RTOL_ODE = 1e-9


# -- the command line, in this process -------------------------------------------------------

_FRESH_FILTERS = list(__import__("warnings").filters)  # a new interpreter's, as at startup


def cli(*args, cwd=None, timeout=None):
    """``python -m hybrid_inverter ARGS`` (in ``cwd``) run in this process: its exit status,
    standard output and error, as :func:`subprocess.run` returns them.

    The command line's ``main`` is what ``python -m hybrid_inverter`` calls, so the tests of
    its outputs, messages and exit codes hold for the process too; it spares each call a
    new interpreter (its imports, the numba kernels' loading: seconds).  An exception that
    escapes (a bug) is printed with its traceback to the captured standard error and
    returns 1, as the process would; warnings go to the captured standard error too (not
    to pytest).  What needs a process of its own (an interrupt, the console script, what
    ``--help`` imports) stays a subprocess.  ``timeout`` is accepted and ignored.
    """
    import contextlib
    import io
    import subprocess
    import traceback
    import warnings

    from hybrid_inverter.cli import main

    out, err = io.StringIO(), io.StringIO()
    here = os.getcwd()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), \
            warnings.catch_warnings():
        warnings.filters[:] = _FRESH_FILTERS
        warnings.showwarning = lambda message, category, filename, lineno, file=None, \
            line=None: sys.stderr.write(warnings.formatwarning(message, category, filename,
                                                               lineno, line))
        try:
            if cwd is not None:
                os.chdir(cwd)
            code = main([str(a) for a in args])
        except SystemExit as exc:  # argparse's usage errors and --help
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
            if not isinstance(exc.code, int | None):
                print(exc.code, file=sys.stderr)
        except Exception:  # noqa: BLE001 - a bug: the process would print it and exit 1
            traceback.print_exc()
            code = 1
        finally:
            os.chdir(here)
    return subprocess.CompletedProcess(["hybrid-inverter", *map(str, args)], code,
                                       out.getvalue(), err.getvalue())
