"""The registry of layers: every feature on top of the switching law, listed once.

The order is the step's: the measurement noise before the laws measure, the feedforward
law's measured output current (a term of its sigma); the delay's sigma,
then hysteresis and the dwell on each law's decision (DESIGN.md 5.2's order); then the
estimator's sums, the droop's boxcars and the parallel inverters' metrics after the
decisions.  :func:`hybrid_inverter.sim.program.layout_of` asks each kind for the layer a batch
needs (:meth:`hybrid_inverter.core.layer.Layer.of`).  A new layer is one class (a subclass of
:class:`~hybrid_inverter.core.layer.Layer`) and one entry here.
"""

from __future__ import annotations

from .droop import Droop
from .estimator import Estimator
from .feedforward import Feedforward
from .noise import Noise
from .parallel import Parallel
from .variants import Delay, Dwell, Hysteresis

__all__ = ["LAYERS", "register"]

#: Every kind of layer, in the step's order.
LAYERS: list[type] = []


def register(kind: type, before: type | None = None) -> type:
    """Add a layer kind to :data:`LAYERS` (at the end, or before ``before``); its rank is
    its place.  Returns ``kind`` (usable as a class decorator)."""
    if kind in LAYERS:
        return kind
    LAYERS.insert(LAYERS.index(before) if before is not None else len(LAYERS), kind)
    for i, k in enumerate(LAYERS):
        k.rank = i
    return kind


for _kind in (Noise, Feedforward, Delay, Hysteresis, Dwell, Estimator, Droop, Parallel):
    register(_kind)
del _kind
