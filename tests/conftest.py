"""Shared test settings: named tolerances, and the paper's Table I."""

import os

os.environ.setdefault("CI", "1")  # no progress bars in test output

import hybrid_inverter  # noqa: E402,F401  (turns on float64 first)

#: Identities that hold to rounding on O(1)-scaled quantities.
RTOL_IDENTITY = 1e-12
#: Agreement of two float64 implementations of the same exponential.
RTOL_EXPM = 1e-12
#: Agreement of the exact ZOH with a DOP853 integration at rtol 1e-13.
RTOL_ODE = 1e-9
