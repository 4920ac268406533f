"""What the driver and the engines share about the sample grid: the block length and the
multiples of a trace's spacing in a span."""

from __future__ import annotations

__all__ = ["DEFAULT_BLOCK_STEPS", "multiples"]

#: Default number of steps per block (about 0.1 s of simulated time at 1 MHz).
DEFAULT_BLOCK_STEPS = 1 << 17


def multiples(a: int, b: int, every: int) -> tuple[int, int]:
    """The multiples of ``every`` in [a, b): ``(first, count)``."""
    first = -(-a // every) * every
    return first, max(0, -(-(b - first) // every))
