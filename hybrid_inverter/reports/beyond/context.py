"""What a section of the beyond-the-paper report runs through: its declaration
(:class:`Section`), its sweeps and figures (:class:`Context`), and the small helpers the
sections share."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ...analysis import criteria
from ...model.params import PARAMETERS
from ...plot import save_figure
from ...sweeps.spec import SpecError, parse_spec
from ...util.toml import read_toml, resolve
from ..reproduce import Claim, sweep_into

__all__ = ["Section", "SweepRun", "Context", "REPORT", "SIZES", "TINY_T_END", "TRACKED"]

#: The report's files are REPORT.md and REPORT.json.
REPORT = "report_beyond"



#: Grid sizes: the shipped specs' (``full``), ``quick`` (each section's coarser grids),
#: ``tiny`` (the quick grids cut to each axis's two ends and 20 ms: for tests, where the
#: claims are computed but need not hold).
SIZES = ("full", "quick", "tiny")



#: The horizon of a tiny run (s).
TINY_T_END = 0.02



#: Fraction of V_m under which the tracking error counts as tracked (the specs' criterion).
TRACKED = 0.01



@dataclass(frozen=True)
class Section:
    """A part of the report: ``run(ctx)`` returns its claims; ``figures`` and ``stores``
    name everything it writes (checked before any section runs)."""

    title: str
    run: Callable[[Context], list[Claim]]
    figures: tuple[str, ...] = ()
    stores: tuple[str, ...] = ()



@dataclass(frozen=True)
class SweepRun:
    """A sweep of a section: the spec that ran, run_sweep's summary, the data set."""

    spec: Any
    summary: dict[str, Any]
    ds: Any



@dataclass
class Context:
    """What a section runs through: sweeps and figures into the folder, numbers, notes."""

    out: Path
    size: str = "full"
    numbers: dict[str, Any] = field(default_factory=dict)
    notes: dict[str, list[str]] = field(default_factory=dict)
    changes: list[str] = field(default_factory=list)  # what quick / tiny changed
    log: Callable[[str], None] = print
    section: Section | None = None

    def sweep(self, name: str, quick: dict[str, Any] | None = None) -> SweepRun:
        """Run the shipped spec ``name`` into ``stores/<its name>``; with ``quick`` sizes,
        its axes or fixed values replaced by ``quick``'s (an integer for a range axis keeps
        the range with that many values)."""

        path = resolve(name, "spec")
        data = read_toml(path, SpecError, "spec")
        full = parse_spec(data, source=str(path))
        spec = full
        if self.size != "full" and quick:
            axes, fixed = dict(data["axes"]), dict(data.get("fixed", {}))
            for key, value in quick.items():
                if key not in axes:
                    fixed[key] = value
                elif isinstance(value, int) and isinstance(axes[key], dict):
                    axes[key] = {**axes[key], "num": value}
                else:
                    axes[key] = value
            spec = parse_spec({**data, "axes": axes, "fixed": fixed}, source=str(path))
        if self.size == "tiny":
            import dataclasses

            spec = dataclasses.replace(
                spec, axes={k: np.unique(v[[0, -1]]) for k, v in spec.axes.items()},
                fixed={**spec.fixed, "t_end": TINY_T_END},  # events halfway through it
                events=tuple(dataclasses.replace(e, t=TINY_T_END / 2) for e in spec.events))
            spec.validate_points()
        if self.section is None or spec.name not in self.section.stores:
            raise RuntimeError(f"store {spec.name!r} is not declared by its section")
        self.changes += _changes(full, spec)
        summary, ds = sweep_into(self.out, spec)
        return SweepRun(spec, summary, ds)

    def figure(self, fig, name: str) -> None:
        """Save ``fig`` as ``name`` in the folder (a file the section declares)."""

        if self.section is None or name not in self.section.figures:
            raise RuntimeError(f"figure {name!r} is not declared by its section")
        save_figure(fig, self.out / name, "--out-dir")

    def note(self, line: str) -> None:
        """A line under the running section's heading in the markdown report."""
        self.notes.setdefault(self.section.title if self.section else "", []).append(line)



def _changes(full, spec) -> list[str]:
    """What a coarser spec changes against the shipped one, one line per value."""
    out = []
    for name, values in full.axes.items():
        used = spec.axes[name]
        if values.shape != used.shape or not np.array_equal(values, used):
            out.append(f"{spec.name}: {name} {_span(values)} -> {_span(used)}")
    for name in sorted(set(full.fixed) | set(spec.fixed)):
        if full.fixed.get(name) != spec.fixed.get(name):
            out.append(f"{spec.name}: {name} = {full.fixed.get(name, 'default')} -> "
                       f"{spec.fixed.get(name, 'default')}")
    return out



def _span(values) -> str:
    v = np.asarray(values)
    return f"{v.size} value{'s' if v.size != 1 else ''} ({v.min():.4g} to {v.max():.4g})"



def _V_m(spec) -> float:

    return float(spec.fixed.get("V_m", PARAMETERS["V_m"].default))



def _along(ds, name: str, dims: tuple[str, ...]) -> np.ndarray:
    """A variable as an array with its dimensions in the order ``dims``."""
    return np.asarray(ds[name].transpose(*dims).values, dtype=np.float64)



_monotone = criteria.monotone



def _nearest(values, target: float) -> int:
    v = np.asarray(values, np.float64)
    return int(np.argmin(np.abs(np.log(v / target)))) if np.all(v > 0) else 0



def _max(a) -> float:
    """The largest finite value (NaN where there is none: no estimate, nothing run)."""
    a = np.asarray(a, np.float64)
    return float(a[np.isfinite(a)].max()) if np.isfinite(a).any() else math.nan



def _hz(f: float) -> str:
    return f"{f / 1e6:g} MHz" if f >= 1e6 else f"{f / 1e3:.4g} kHz"



def _pct(x) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{100 * x:.1f} %"
