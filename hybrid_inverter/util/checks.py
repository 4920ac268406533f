"""Argument checks shared by the Python API and the CLI, and the cost guard of a run.

The API checks what the CLI checks: a bad argument is an :class:`ArgumentError` (a
``ValueError``) whose one-line message names the argument and the allowed values.

The cost guard: a run far beyond the usual asks to be confirmed (``--yes`` on the command
line, ``yes=True`` in :func:`hybrid_inverter.sweeps.sweep.run_sweep`).  "Far beyond" is an
estimated :data:`MAX_SECONDS` (an hour) at the rates measured on the reference machine
(2 vCPU, numba engine), or a trace larger than :data:`MAX_TRACE_BYTES`.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass

__all__ = ["ArgumentError", "CostError", "integer", "one_of", "Cost", "require_affordable",
           "MAX_SECONDS", "MAX_TRACE_BYTES"]


class ArgumentError(ValueError):
    """A bad argument (the message is one line and names it)."""


class CostError(ArgumentError):
    """A run far beyond the usual cost, not confirmed."""


def integer(name: str, value, minimum: int = 1, maximum: int | None = None) -> int:
    """``value`` as an int in ``[minimum, maximum]``; booleans and non-integers refused."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ArgumentError(f"{name} = {value!r} must be an integer >= {minimum}")
    v = int(value)
    if v < minimum or (maximum is not None and v > maximum):
        rng = f">= {minimum}" if maximum is None else f"in {minimum}..{maximum:,}"
        raise ArgumentError(f"{name} = {v} must be an integer {rng}")
    return v


def one_of(name: str, value, allowed) -> str:
    if value not in allowed:
        raise ArgumentError(f"{name} = {value!r} is unknown: choose one of "
                            f"{', '.join(map(str, allowed))}")
    return value


#: Measured here (2 vCPU, AVX-512; benchmarks/throughput.py and single runs): one system
#: advances about 1.6e7 steps/s on the numba engine (2e7 with a trace at every 100th
#: sample: recorded inside the kernel, it costs next to nothing), a batch up to about 64
#: times that (1e9 system-steps/s).  A trace's memory is limited separately.
RATE_PER_SYSTEM = 1.6e7
PARALLEL_LANES = 64
#: Runs estimated to take longer than this need confirming (one hour).
MAX_SECONDS = 3600.0
#: Traces larger than this need confirming (held in memory before they are written).
MAX_TRACE_BYTES = 4 * 2**30
#: Memory per stored sample of a trace (the state, the reference, u, the index, and the
#: labelled copy written to disk).
TRACE_BYTES_PER_SAMPLE = 128


@dataclass(frozen=True)
class Cost:
    """What a run will cost: system-steps, the batch size, and the trace it keeps."""

    system_steps: int
    n_systems: int = 1
    trace_samples: int = 0  # samples kept in a trace, over all systems (0: no trace)

    @property
    def seconds(self) -> float:
        """Estimated run time here."""
        lanes = min(max(1, self.n_systems), PARALLEL_LANES)
        return self.system_steps / (RATE_PER_SYSTEM * lanes)

    @property
    def trace_bytes(self) -> int:
        return self.trace_samples * TRACE_BYTES_PER_SAMPLE

    def excess(self) -> str | None:
        """Why the run needs confirming, or None."""
        if self.seconds > MAX_SECONDS:
            return (f"{self.system_steps:,} system-steps, an estimated {_duration(self.seconds)}"
                    f" here (the limit without confirmation is {_duration(MAX_SECONDS)})")
        if self.trace_bytes > MAX_TRACE_BYTES:
            return (f"a trace of {self.trace_samples:,} samples, about "
                    f"{self.trace_bytes / 2**30:.1f} GiB in memory (the limit without "
                    f"confirmation is {MAX_TRACE_BYTES / 2**30:.0f} GiB; --save-every "
                    "keeps fewer samples)")
        return None


def _duration(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    if seconds < 2 * 86400:
        return f"{seconds / 3600:.1f} h"
    if seconds < 2 * 365 * 86400:
        return f"{seconds / 86400:.0f} days"
    return f"{seconds / (365 * 86400):.3g} years"


def require_affordable(cost: Cost, yes: bool, flag: str = "--yes") -> None:
    """Raise CostError unless the run is within the usual cost or ``yes`` confirms it."""
    why = cost.excess()
    if why is not None and not yes:
        raise CostError(f"the run needs {why}: pass {flag} to run it anyway")
