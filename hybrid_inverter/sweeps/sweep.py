"""Sweeps: a grid of parameter values, run chunk by chunk into a resumable zarr store.

The grid of a :class:`~hybrid_inverter.sweeps.spec.SweepSpec` is cut into chunks that are
contiguous in C order (so each is one flat range of grid points and one rectangular
block of the N-D store). Each chunk is one call of an engine on a padded batch of fixed
size (one compiled program for every chunk), its metrics are written into the chunk's
region of every variable, and only then is the chunk marked done. A killed sweep loses at
most the chunks in flight; the same command resumes with the chunks not marked done.

The result folder is a :class:`~hybrid_inverter.sweeps.store.SweepStore`: a zarr v3 group that
``xarray.open_zarr`` reads as a labelled dataset with one dimension per axis
(:func:`open_sweep`), the store's identity, and one completion record per chunk that carries
the checksums of what was written.  Resuming verifies every record against the data: a
chunk that is missing, truncated or changed is computed again, never trusted.  One process
writes a store at a time (an advisory lock).
"""

from __future__ import annotations

import json
import logging
import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.verdict import NOT_COMPUTED, Verdict, classify, predict, tracked
from ..sim import cf, engines
from ..sim.scenario import run_scenario
from ..sim.simulate import progress_enabled, simulate
from ..util import checks, jsonio, outputs
from ..util.status import Status
from ..util.text import printable
from .spec import SweepSpec
from .store import MARKER as _MARKER
from .store import StoreBusy, SweepError, SweepStore
from .variables import VARIABLES, variables_of

log = logging.getLogger(__name__)

__all__ = [
    "VARIABLES",
    "SweepError",
    "StoreBusy",
    "SweepStore",
    "verify_store",
    "DEFAULT_CHUNK_POINTS",
    "DEFAULT_MAX_POINTS",
    "chunk_shape_for",
    "chunk_points_for_budget",
    "run_sweep",
    "open_sweep",
    "agreement",
]

#: Memory in flight per grid point of a chunk (parameters, coefficients, state, metrics
#: and their padded copies; an upper bound over the engines).
BYTES_PER_POINT = 1024
#: Default memory budget of one chunk, and the chunk size it gives.
DEFAULT_MEMORY_BUDGET_MIB = 16
DEFAULT_CHUNK_POINTS = DEFAULT_MEMORY_BUDGET_MIB * 2**20 // BYTES_PER_POINT  # 16,384


def chunk_points_for_budget(mib: float) -> int:
    """Grid points per chunk that fit a memory budget of ``mib`` MiB (at least 1)."""
    return max(1, int(mib * 2**20) // BYTES_PER_POINT)
#: Most worker processes of the local Dask cluster.
MAX_WORKERS = 1024
#: Grids larger than this need an explicit ``yes=True`` (``--yes``).
DEFAULT_MAX_POINTS = 250_000

def chunk_shape_for(shape: tuple[int, ...], chunk_points: int) -> tuple[int, ...]:
    """The largest C-contiguous block of at most ``chunk_points`` points (>= 1 point).

    The block is (1, ..., 1, c_k, n_{k+1}, ..., n_d): every chunk of the store is then one
    contiguous flat range of grid points.
    """
    chunk_points = max(1, int(chunk_points))
    out = list(shape)
    tail = 1
    for k in range(len(shape) - 1, -1, -1):
        if tail * shape[k] <= chunk_points:
            tail *= shape[k]
            continue
        out[k] = max(1, chunk_points // tail)
        for j in range(k):
            out[j] = 1
        break
    return tuple(out)


@dataclass(frozen=True)
class _Chunk:
    index: int
    region: tuple[slice, ...]
    shape: tuple[int, ...]  # the whole grid's

    @property
    def size(self) -> int:
        return int(np.prod([r.stop - r.start for r in self.region]))

    @property
    def flat(self) -> np.ndarray:
        """Flat grid indices of the chunk, C order (one contiguous range)."""
        start = int(np.ravel_multi_index([r.start for r in self.region], self.shape))
        return np.arange(start, start + self.size, dtype=np.int64)


def _chunks(shape: tuple[int, ...], chunk: tuple[int, ...]) -> list[_Chunk]:
    grid = [math.ceil(n / c) for n, c in zip(shape, chunk, strict=True)]
    out = []
    for index, pos in enumerate(np.ndindex(*grid)):
        region = tuple(slice(p * c, min((p + 1) * c, n))
                       for p, c, n in zip(pos, chunk, shape, strict=True))
        out.append(_Chunk(index=index, region=region, shape=tuple(shape)))
    return out


def _chunk_metrics(spec: SweepSpec, flat: np.ndarray, pad_to: int, engine: str,
                   block_steps: int, progress: Callable[[int], None] | None):
    n = flat.size
    padded = np.concatenate([flat, np.full(pad_to - n, flat[-1])]) if pad_to > n else flat
    log.debug("grid points %d .. %d: a batch of %d (padded to %d), engine %s, blocks of %d "
              "samples%s", int(flat[0]), int(flat[-1]), n, padded.size, engine, block_steps,
              ", scheduled" if spec.events else "")
    # the batch's parameters, built once (a scheduled run builds its segments itself, and
    # needs these only for the progress' total)
    params = spec.params(padded) if progress is not None or not spec.events else None
    if progress is None:
        progress = False
    else:  # the engines report samples of the batch: as a fraction of the chunk
        total = max(1, int(np.max(params.n_steps)))
        report = progress

        def progress(k):
            report(k / total)
    if spec.events:  # a scheduled run per point; the metrics refer to the final segment

        r = run_scenario(spec.scenario(padded), engine=engine, block_steps=block_steps,
                         progress=progress, metrics=spec.metrics)
    else:

        r = simulate(params, engine=engine, block_steps=block_steps, progress=progress,
                     metrics=spec.metrics)
    p, metrics = r.params.flat(), r.metrics
    out = {name: np.asarray(metrics[name]).reshape(-1)[:n] for name in variables_of(spec)
           if name in metrics}
    out["status"] = out["status"].astype(np.int8)
    out["theory_status"] = out["theory_status"].astype(np.int8)
    out["switchings"] = out["switchings"].astype(np.int64)
    out["n_steps"] = np.asarray(p.run.n_steps)[:n]
    # relative to the reference's amplitude at the end: under droop, the droop's V_m
    V_m = out["V_m_final"] if "V_m_final" in out else np.asarray(p.reference.V_m)[:n]

    out["tracked"] = tracked(out["status"], out["tracking_error"], V_m, spec.tracked_below)

    out["verdict"] = classify(out["status"], out["tracking_error"], out["previous_error"],
                              out["fundamental_error"], V_m,
                              converged_below=spec.tracked_below,
                              lost_above=spec.lost_above, growth=spec.growth,
                              dc_error=out["dc_error"])
    out["estimated_verdict"] = predict(out["predicted_margin_sampled"],
                                       out["estimated_error_sampled"], V_m,
                                       converged_below=spec.tracked_below,
                                       lost_above=spec.lost_above)
    return out, sum(int(x) for x in out["n_steps"])  # exact, whatever the counts


def _run_chunk(spec: SweepSpec, path: str, ch: _Chunk, pad_to: int, engine: str,
               block_steps: int, progress: Callable[[float], None] | None = None
               ) -> tuple[int, int]:
    """Compute one chunk, write its region, then record it. Returns (points, steps).
    ``progress`` (optional) is told the points' worth of the chunk done as it goes."""
    store = SweepStore(path)
    values, steps = _chunk_metrics(spec, ch.flat, pad_to, engine, block_steps,
                                   None if progress is None
                                   else (lambda frac: progress(frac * ch.size)))
    shape = tuple(r.stop - r.start for r in ch.region)
    store.write_chunk(ch.index, ch.region, {k: v.reshape(shape) for k, v in values.items()})
    return ch.size, steps


def _run_dask(spec, store, todo, pad_to, engine, block_steps, bar, scheduler, workers):
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise SweepError("executor 'dask' needs dask.distributed "
                         "(pip install 'dask[distributed]')") from None
    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        cluster = LocalCluster(n_workers=max(1, workers), threads_per_worker=1,
                               processes=True, dashboard_address=None)
        client = Client(cluster)
    try:
        futures = [client.submit(_run_chunk, spec, str(store.path), ch, pad_to, engine,
                                 block_steps, pure=False) for ch in todo]
        for future in as_completed(futures):
            bar.chunk_done(*future.result())
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


class _Progress:
    """A tqdm bar on a terminal; otherwise a plain line per chunk (at most every 10 s)."""

    def __init__(self, total_points: int, done_points: int, enabled):

        # None: a bar on a terminal, plain lines otherwise; True: a bar; False: silent
        self.silent = enabled is False
        self.tty = progress_enabled() if enabled is None else bool(enabled)
        self.total_points = total_points
        self.points = done_points
        self.session_points = 0
        self.partial, self.shown = 0.0, 0  # of the chunk in flight: done, on the bar
        self.steps = 0
        self.t0 = time.perf_counter()
        self.last = 0.0
        self.bar = None
        if self.tty:
            from tqdm import tqdm

            self.bar = tqdm(total=total_points, initial=done_points, unit="pt",
                            desc="sweep", leave=True, dynamic_ncols=True)

    def within(self, points: float) -> None:
        """The chunk in flight has done ``points`` more points' worth of its samples."""
        self.partial += points
        if self.bar is not None:  # whole points (tqdm shows a float count with decimals)
            whole = int(self.partial) - self.shown
            if whole > 0:
                self.shown += whole
                self.bar.update(whole)
        elif not self.silent:
            self._line(final=False)

    def chunk_done(self, points: int, steps: int) -> None:
        self.points += points
        self.steps += steps
        self.session_points += points
        rate = self.steps / max(1e-9, time.perf_counter() - self.t0)
        if self.bar is not None:
            self.bar.set_postfix_str(f"{rate:.3g} system-steps/s", refresh=False)
            self.bar.update(points - self.shown)
        self.partial, self.shown = 0.0, 0
        if self.bar is None and not self.silent:
            self._line(final=self.points == self.total_points, rate=rate)

    def _line(self, final: bool, rate: float | None = None) -> None:
        """A plain progress line, at most every 10 s (and at the end)."""
        now = time.perf_counter() - self.t0
        if not final and now - self.last < 10.0:
            return
        self.last = now
        points = self.points + self.partial
        session = self.session_points + self.partial
        left = self.total_points - points
        eta = left * now / max(1e-9, session)
        print(f"sweep: {int(points):,}/{self.total_points:,} points"
              + (f", {rate:.3g} system-steps/s" if rate is not None else "")
              + f", {now:.0f} s elapsed" + (f", ETA {eta:.0f} s" if left > 0 else ""),
              file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def run_sweep(
    spec: SweepSpec,
    out: str | os.PathLike,
    *,
    overwrite: bool = False,
    engine: str = "auto",
    chunk_points: int = DEFAULT_CHUNK_POINTS,
    block_steps: int = engines.DEFAULT_BLOCK_STEPS,
    yes: bool = False,
    max_points: int = DEFAULT_MAX_POINTS,
    progress: bool | None = None,
    spec_text: str = "",
    stop_after_chunks: int | None = None,
    executor: str = "local",
    scheduler: str | None = None,
    workers: int = 2,
) -> dict[str, Any]:
    """Run (or resume) a sweep into the store at ``out``; return the agreement summary.

    ``executor="local"`` runs the chunks here, one after another (each chunk uses every
    core through the engine); ``executor="dask"`` makes each chunk a Dask task that writes
    its own region of the store, on the cluster at ``scheduler`` (an address) or on a
    local cluster of ``workers`` processes.

    Resuming verifies every chunk already recorded against its checksums; damaged or
    missing chunks are computed again.  The store is locked for the whole run.

    Raises:
        SweepError: ``out`` holds another spec's results (without ``overwrite``), is not a
            sweep store (never replaced, even with ``overwrite``), is in use by another
            process (StoreBusy), or the grid exceeds ``max_points`` without ``yes``.
        CostError: the run would take far longer than usual (see
            :mod:`hybrid_inverter.util.checks`) without ``yes``.
        ArgumentError: a bad argument; EngineError: an unknown or unavailable engine.
    """
    if not isinstance(spec, SweepSpec):
        raise checks.ArgumentError(f"spec must be a SweepSpec (load_spec or parse_spec), not "
                                   f"{type(spec).__name__}")
    chunk_points = checks.integer("chunk_points", chunk_points)
    block_steps = checks.integer("block_steps", block_steps)
    max_points = checks.integer("max_points", max_points)
    workers = checks.integer("workers", workers, maximum=MAX_WORKERS)
    checks.one_of("executor", executor, ("local", "dask"))
    if stop_after_chunks is not None:
        stop_after_chunks = checks.integer("stop_after_chunks", stop_after_chunks, minimum=0)
    used = engines.resolve(engine)
    if spec.n_points > max_points and not yes:
        raise SweepError(f"the grid has {spec.n_points:,} points, more than the limit of "
                         f"{max_points:,}: pass --yes to run it anyway")
    checks.require_affordable(checks.Cost(spec.system_steps, n_systems=spec.n_points), yes)
    store = SweepStore(out)
    # checked before the lock is taken, so that a folder of the user's gets no lock file
    store.check_usable_or_busy(replacing=overwrite)
    with store.lock():
        chunk = _open_for_writing(store, spec, chunk_points, used, spec_text, overwrite)
        return _run_locked(store, spec, chunk, used, block_steps, progress,
                           stop_after_chunks, executor, scheduler, workers)


def _open_for_writing(store: SweepStore, spec: SweepSpec, chunk_points: int, engine: str,
                      spec_text: str, overwrite: bool) -> tuple[int, ...]:
    """Create, replace or reopen the store (the lock held); its chunk shape."""
    kind = store.kind()
    store.check_usable(replacing=overwrite)  # again, under the lock
    fresh = kind in ("missing", "empty") or overwrite
    if kind == "legacy" and not overwrite:
        raise SweepError(f"{store.shown} was written by hybrid_inverter < 0.2 (no checksums "
                         "to verify it by): --overwrite to compute it again")
    if kind == "store" and not overwrite:
        try:
            group = store.group()
        except SweepError:
            if store.recorded():
                raise
            fresh = True  # killed while being created: nothing was computed, start again
        else:
            if group.attrs["spec"] != spec.canonical_json():
                name = printable(json.loads(group.attrs["spec"]).get("name") or "unnamed", 60)
                raise SweepError(f"{store.shown} holds results of a different spec ({name}): "
                                 "use another --out, or --overwrite to replace them")
            if group.attrs["engine"] != engine:
                # engines agree within tolerances, not bit for bit: never mix them in a store
                stored = printable(group.attrs["engine"], 40)
                raise SweepError(f"{store.shown} was computed with engine {stored!r}, not "
                                 f"{engine!r}: resume with --engine {stored}, or --overwrite "
                                 "to start again")
    if fresh:
        if kind in ("store", "legacy"):
            store.clear()
        store.create(spec, chunk_shape_for(spec.shape, chunk_points), engine, spec_text)
    return tuple(json.loads(store.group().attrs["chunk_shape"]))


def _run_locked(store, spec, chunk, used, block_steps, progress, stop_after_chunks, executor,
                scheduler, workers) -> dict[str, Any]:
    chunks = _chunks(spec.shape, chunk)
    names = list(variables_of(spec))
    check = store.verify(chunks, names)
    store.drop_records(check.bad)  # computed again below; the summary lists them
    done = check.good
    todo = [ch for ch in chunks if ch.index not in done]
    pad_to = int(np.prod(chunk))
    done_points = sum(ch.size for ch in chunks if ch.index in done)
    if stop_after_chunks is not None:
        todo = todo[:stop_after_chunks]
    log.info("%s: %d chunk(s) of up to %s points: %d stored and verified, %d damaged, "
             "%d to compute (engine %s)", store.shown, len(chunks), f"{pad_to:,}", len(done),
             len(check.bad), len(todo), used)
    bar = _Progress(spec.n_points, done_points, progress)
    try:
        if executor == "local":
            for ch in todo:
                t0 = time.perf_counter()
                bar.chunk_done(*_run_chunk(spec, str(store.path), ch, pad_to, used, block_steps,
                                           None if bar.silent else bar.within))
                log.info("chunk %d: %s point(s) computed and stored in %.2f s", ch.index,
                         f"{ch.size:,}", time.perf_counter() - t0)
        else:
            _run_dask(spec, store, todo, pad_to, used, block_steps, bar, scheduler, workers)
    finally:
        bar.close()
    done = done | {ch.index for ch in todo}
    complete = len(done) == len(chunks)
    summary: dict[str, Any] = {"complete": complete, "n_points": spec.n_points,
                               "n_chunks": len(chunks), "computed_chunks": len(todo),
                               "engine": used,
                               "recomputed_chunks": sorted(check.bad),
                               "coordinates_rewritten": check.coordinates_rewritten}
    if complete:
        ds = store.load(["predicted_stable", "tracked", "status", "theory_status",
                         "predicted_margin", "tracking_error", "verdict", "estimated_verdict"])
        if np.any(np.asarray(ds["status"].values) < 0):  # the data, not the records
            raise SweepError(f"{store.shown}: every chunk is recorded but some points are not "
                             "computed: run 'hybrid-inverter sweep --verify' on it")
        summary.update(agreement(ds))
        summary["verdicts"] = verdicts(ds)
        store.set_attrs(agreement=jsonio.dumps(summary["agreement"]), complete=True)
    return summary


def verify_store(path: str | os.PathLike) -> dict[str, Any]:
    """Check a store without changing its data: metadata, coordinates, every chunk.

    Coordinates that differ from the spec are rewritten (they are the spec's values).
    Returns a JSON-ready report; raises SweepError when the store cannot be read at all.
    """
    store = SweepStore(path)
    kind = store.kind()
    if kind == "legacy":
        raise SweepError(f"{store.shown} was written by hybrid_inverter < 0.2 and has no "
                         "checksums to verify: compute it again with --overwrite")
    if kind != "store":
        raise SweepError(f"{store.shown} is not a sweep store (no {printable(_MARKER)} in it)")
    with store.lock():
        spec = store.spec()
        chunk = tuple(json.loads(store.group().attrs["chunk_shape"]))
        chunks = _chunks(spec.shape, chunk)
        check = store.verify(chunks, list(variables_of(spec)))
    return {"store": str(path), "spec": spec.name or spec.source, "n_points": spec.n_points,
            "n_chunks": len(chunks), "verified_chunks": len(check.good),
            "damaged_chunks": {str(k): v for k, v in sorted(check.bad.items())},
            "not_computed_chunks": len(chunks) - len(check.good) - len(check.bad),
            "coordinates_rewritten": check.coordinates_rewritten,
            "certificates": check.certificates,
            "intact": not check.bad and check.certificates in (None, "ok")}


def open_sweep(path: str | os.PathLike):
    """The labelled N-D result set of a sweep store, read into memory (``xarray.Dataset``).

    Raises SweepError when ``path`` is not a store or a chunk cannot be read.
    """
    store = SweepStore(path)
    if store.kind() not in ("store", "legacy"):
        raise SweepError(f"{store.shown} is not a sweep store (no {printable(_MARKER)} in it)")
    return store.load_all()


def select(ds, picks: dict[str, str]):
    """The slice of a store's data set at one value of each axis in ``picks`` (axis name ->
    the value as text, e.g. from ``plot --sel NAME=VALUE``): each picked axis is dropped,
    its value kept as a scalar coordinate (figure titles name it).  A value must be one of
    the axis's grid values (to 1e-9 relative; a ``load`` axis by its name).

    Raises:
        SweepError: naming the axis and its values, for an axis the store does not have
            or a value not on its grid.
    """
    dims = list(ds["status"].dims)
    out = ds
    for name, text in picks.items():
        if name not in dims:
            raise SweepError(f"--sel {printable(name, 40)}: not an axis of this sweep; its "
                             f"axes are {', '.join(dims)}")
        coord = ds[name]
        values = np.asarray(coord.values)
        words = coord.attrs.get("choices")  # a load axis: the index of each name
        words = [str(w) for w in (json.loads(words) if isinstance(words, str) else words)
                 ] if words is not None else None
        shown = ", ".join(words[int(v)] for v in values) if words else ", ".join(
            f"{v:g}" for v in values)
        try:
            value = float(words.index(text)) if words and text in words else float(text)
        except ValueError:
            value = math.nan
        hit = np.nonzero(np.isclose(values.astype(float), value, rtol=1e-9, atol=0.0))[0]
        if hit.size != 1:
            raise SweepError(f"--sel {printable(name, 40)}={printable(text, 40)}: not a value "
                             f"of the axis; its values are {shown}")
        out = out.isel({name: int(hit[0])})
    return out


#: ``export``'s table formats (file suffixes).
EXPORT_FORMATS = ("csv", "parquet")


def metrics_table(ds):
    """A store's results as a ``pandas.DataFrame``: a row per grid point (C order), the
    axes first, then every variable; the status and verdict codes as words (``ok``,
    ``converged``, ...; ``not_computed`` where a point is not computed yet)."""

    dims = list(ds["status"].dims)
    df = ds.to_dataframe().reset_index()[
        dims + sorted(ds.data_vars)]
    for name in df.columns:
        df[name] = cf.as_words(name, df[name])
    return df


def export_store(path: str | os.PathLike, out: str | os.PathLike, fmt: str) -> int:
    """Write a store's :func:`metrics_table` to ``out`` as ``fmt`` (csv or parquet; the
    store's attributes as ``#`` lines of a CSV, as the file's metadata in Parquet).
    Returns the rows written.  Raises SweepError (not a store, parquet without pyarrow)."""

    if fmt not in EXPORT_FORMATS:
        raise SweepError(f"--format {printable(fmt, 20)}: must be one of "
                         f"{', '.join(EXPORT_FORMATS)}")
    if fmt == "parquet":
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise SweepError("--format parquet needs pyarrow (pip install "
                             "'hybrid_inverter[parquet]' or pip install pyarrow)") from None
    ds = open_sweep(path)
    df = metrics_table(ds)
    attrs = {k: (v if isinstance(v, str) else jsonio.dumps(v)) for k, v in ds.attrs.items()}

    def write(tmp) -> None:
        if fmt == "parquet":
            df.attrs.update(attrs)  # pandas keeps DataFrame.attrs in the Parquet metadata
            df.to_parquet(tmp, index=False)
            return
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            for key in ("Conventions", "title", "history", "source", "spec"):
                if key in attrs:
                    fh.write(f"# {key} = {jsonio.dumps(attrs[key])}\n")
            df.to_csv(fh, index=False, float_format="%.17g")

    outputs.write_file(out, write, "--out")
    return len(df)


def _first_false(mask: np.ndarray, axis: int) -> np.ndarray:
    """Index of the first False along ``axis`` after at least one True; -1 if none."""
    m = np.moveaxis(mask, axis, -1)
    lost = ~m
    first_lost = np.where(lost.any(-1), lost.argmax(-1), -1)
    # a line that starts out untracked has no boundary to report
    return np.where(m[..., 0], first_lost, -1)


def _predicted_crossing(margin: np.ndarray, values: np.ndarray, axis: int
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Where the margin first reaches 1, linearly interpolated between grid points.

    Returns the axis value and the fractional grid index there (NaN where never).
    """
    m = np.moveaxis(margin, axis, -1)
    above = m >= 1.0
    idx = np.where(above.any(-1) & ~above[..., 0], above.argmax(-1), -1)
    out = np.full(idx.shape, np.nan)
    pos = np.full(idx.shape, np.nan)
    ok = idx > 0
    j = idx[ok]
    lo = np.take_along_axis(m[ok], (j - 1)[:, None], -1)[:, 0]
    hi = np.take_along_axis(m[ok], j[:, None], -1)[:, 0]
    with np.errstate(invalid="ignore"):  # hi = inf (no operating point): the grid point
        frac = np.clip(np.nan_to_num((1.0 - lo) / np.where(hi != lo, hi - lo, 1.0)), 0.0, 1.0)
    out[ok] = values[j - 1] + frac * (values[j] - values[j - 1])
    pos[ok] = j - 1 + frac
    return out, pos


def agreement(ds) -> dict[str, Any]:
    """Theorem 1 against the simulation: a confusion matrix and boundaries per grid line."""

    pred = np.asarray(ds["predicted_stable"].values, bool)
    tracked = np.asarray(ds["tracked"].values, bool)
    ran = np.asarray(ds["status"].values) >= 0
    # points no theorem covers (the decentralised law of parallel inverters, a nonlinear
    # load) predict nothing: left out of the matrix, counted apart
    uncovered = (np.isin(np.asarray(ds["theory_status"].values),
                         (Status.NOT_COVERED, Status.NONLINEAR))
                 if "theory_status" in ds else np.zeros(pred.shape, bool))
    computed = ran & ~uncovered
    conf = {
        "not_covered": int(np.sum(ran & uncovered)),
        "predicted_stable_and_tracked": int(np.sum(pred & tracked & computed)),
        "predicted_stable_not_tracked": int(np.sum(pred & ~tracked & computed)),
        "predicted_unstable_but_tracked": int(np.sum(~pred & tracked & computed)),
        "predicted_unstable_not_tracked": int(np.sum(~pred & ~tracked & computed)),
    }
    n = max(1, int(np.sum(computed)))
    conf["accuracy"] = (conf["predicted_stable_and_tracked"]
                        + conf["predicted_unstable_not_tracked"]) / n
    margin = np.asarray(ds["predicted_margin"].values)
    dims = list(ds["tracking_error"].dims)
    lines = {}
    for axis, name in enumerate(dims):
        values = np.asarray(ds[name].values)
        if values.size < 2:
            continue
        first = _first_false(tracked, axis)
        empirical = np.where(first >= 0, values[np.maximum(first, 0)], np.nan)
        predicted, predicted_pos = _predicted_crossing(margin, values, axis)
        both = np.isfinite(empirical) & np.isfinite(predicted)
        step = float(np.median(np.abs(np.diff(values))))
        # in grid steps (index units), so that log-spaced axes count steps too
        diff_steps = (first - predicted_pos)[both]
        lines[name] = {
            "n_lines": int(first.size),
            "n_with_both_boundaries": int(np.sum(both)),
            "n_empirical_only": int(np.sum(np.isfinite(empirical) & ~np.isfinite(predicted))),
            "n_predicted_only": int(np.sum(~np.isfinite(empirical) & np.isfinite(predicted))),
            # why a line with a predicted cutoff has no empirical boundary: it tracks
            # throughout, or it does not track at its first point
            "n_predicted_only_tracked_throughout": int(np.sum(
                ~np.isfinite(empirical) & np.isfinite(predicted)
                & np.moveaxis(tracked, axis, -1).all(-1))),
            "n_predicted_only_untracked_at_start": int(np.sum(
                ~np.isfinite(empirical) & np.isfinite(predicted)
                & ~np.moveaxis(tracked, axis, -1)[..., 0])),
            "grid_step": step,
            "median_abs_difference_in_steps": (float(np.median(np.abs(diff_steps)))
                                               if diff_steps.size else None),
            "max_abs_difference_in_steps": (float(np.max(np.abs(diff_steps)))
                                            if diff_steps.size else None),
            "fraction_within_one_step": (float(np.mean(np.abs(diff_steps) <= 1.0))
                                         if diff_steps.size else None),
            "empirical": empirical.tolist() if empirical.ndim else float(empirical),
            "predicted": predicted.tolist() if predicted.ndim else float(predicted),
        }
    return {"agreement": {"confusion": conf, "boundaries": lines}}


def verdicts(ds) -> dict[str, Any]:
    """The sampled-data verdicts (hybrid_inverter.core.verdict): counts, the sampled-data
    estimate's verdicts' agreement with them (the three classes), and both per f_s where
    f_s is an axis."""

    v = np.asarray(ds["verdict"].values)
    pred = np.asarray(ds["estimated_verdict"].values)

    def counts(sel) -> dict[str, Any]:  # sel: flat indices of the grid
        vv, pp = v.reshape(-1)[sel], pred.reshape(-1)[sel]
        out: dict[str, Any] = {c.label: int(np.sum(vv == c)) for c in Verdict}
        out["not_computed"] = int(np.sum(vv == NOT_COMPUTED))
        out["estimated"] = {c.label: int(np.sum(pp == c)) for c in Verdict}
        known = (vv != NOT_COMPUTED) & (pp != NOT_COMPUTED)
        out["n_estimated"] = int(np.sum(known))
        out["estimate_agrees"] = (float(np.mean(vv[known] == pp[known])) if np.any(known)
                                    else None)
        return out

    result: dict[str, Any] = {"all": counts(np.arange(v.size))}
    dims = list(ds["verdict"].dims)
    if "f_s" in dims:
        axis = dims.index("f_s")
        result["per_f_s"] = [
            {"f_s": float(f), **counts(np.take(np.arange(v.size).reshape(v.shape), j,
                                                axis=axis).reshape(-1))}
            for j, f in enumerate(np.asarray(ds["f_s"].values))]
    return result
