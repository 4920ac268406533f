"""The figures' style for print: mathtext symbols and units, the width, font sizes, titles
and legends outside the data.  One place for all of it; :mod:`hybrid_inverter.plot` draws
with it.

Nothing here imports matplotlib at import time: the command line parses ``--width``
without it, and the print settings (font sizes, line widths) apply only inside
:func:`figure_style`, never globally::

    with figure_style("single"):          # 3.5 in, a journal column
        fig, _ = plot.plot_sweep(ds)
        plot.save_figure(fig, "map.pdf")
"""

from __future__ import annotations

import contextlib
import contextvars
import math
import re
from dataclasses import dataclass

from ..model.params import PARAMETERS

__all__ = ["WIDTHS", "MIN_WIDTH", "MAX_WIDTH", "parse_width", "figure_style", "width",
           "figsize", "columns", "label", "symbol", "units_text", "quantity", "title",
           "legend_outside", "LEGEND_OUTSIDE", "plain_log_ticks"]

#: The presets of ``--width``, in inches: a journal column and a full page width.
WIDTHS = {"single": 3.5, "double": 7.16}
#: The range of a width given in inches.
MIN_WIDTH, MAX_WIDTH = 1.0, 20.0
#: The narrowest a panel of a multi-panel figure gets before the panels stack (inches).
MIN_PANEL = 2.3


def parse_width(text) -> float:
    """A width in inches from ``text``: a number from 1 to 20, or ``single`` / ``double``.

    Raises:
        ValueError: one line saying what is allowed.
    """
    key = str(text).strip().lower()
    if key in WIDTHS:
        return WIDTHS[key]
    try:
        value = float(key)
    except ValueError:
        value = math.nan
    if not MIN_WIDTH <= value <= MAX_WIDTH:  # NaN and inf fail too
        raise ValueError(f"{str(text)[:40]!r} is not a figure width: give inches from "
                         f"{MIN_WIDTH:g} to {MAX_WIDTH:g}, or single ({WIDTHS['single']:g} "
                         f"in, a journal column) or double ({WIDTHS['double']:g} in, a page "
                         "width)")
    return value


@dataclass
class _Style:
    width: float
    rc: object = None  # the rc_context entered for this style (lazily: first figure)


_STYLE: contextvars.ContextVar[_Style | None] = contextvars.ContextVar("style", default=None)


def _rc(w: float) -> dict:
    """Print settings for a figure ``w`` inches wide: 8 pt text (7 pt ticks and legends)
    up to a page width, growing in proportion beyond it (a poster scales the page)."""
    base = 8.0 * max(1.0, w / WIDTHS["double"])
    small = base - 1.0
    line = 0.6 * base / 8.0
    return {"font.size": base, "axes.titlesize": base, "axes.labelsize": base,
            "figure.titlesize": base + 0.5, "xtick.labelsize": small,
            "ytick.labelsize": small, "legend.fontsize": small,
            "legend.title_fontsize": small, "axes.linewidth": line,
            "xtick.major.width": line, "ytick.major.width": line,
            "xtick.minor.width": 0.8 * line, "ytick.minor.width": 0.8 * line,
            "xtick.major.size": 3.0, "ytick.major.size": 3.0, "xtick.minor.size": 1.8,
            "ytick.minor.size": 1.8, "lines.markersize": 4.0, "grid.linewidth": 0.5,
            "legend.handlelength": 1.8, "legend.columnspacing": 1.2,
            "figure.constrained_layout.h_pad": 0.03, "figure.constrained_layout.w_pad": 0.03}


@contextlib.contextmanager
def figure_style(w: float | str | None = "double"):
    """Figures drawn inside are ``w`` inches wide (a number, ``single`` or ``double``; the
    height follows each figure's own aspect ratio) with print font sizes and line widths.
    ``None``: no change (each figure's own size, matplotlib's settings).  The settings are
    matplotlib rcParams, entered at the first figure drawn inside and restored on exit."""
    if w is None:
        yield None
        return
    style = _Style(parse_width(w) if isinstance(w, str) else float(w))
    if not MIN_WIDTH <= style.width <= MAX_WIDTH:
        raise ValueError(f"width {style.width:g} in: must be from {MIN_WIDTH:g} to "
                         f"{MAX_WIDTH:g} in")
    token = _STYLE.set(style)
    try:
        yield style.width
    finally:
        _STYLE.reset(token)
        if style.rc is not None:
            style.rc.__exit__(None, None, None)


def width() -> float | None:
    """The width of the :func:`figure_style` in force (inches), or None."""
    style = _STYLE.get()
    return None if style is None else style.width


def figsize(nominal: tuple[float, float]) -> tuple[float, float]:
    """A new figure's size: ``nominal`` (width, height) outside :func:`figure_style`;
    inside it the style's width and the height of the same aspect ratio, except that a
    figure narrower than ``nominal`` shrinks its height only by the square root of the
    ratio (its text keeps its print size, so it needs relatively more room: a page-wide
    figure drawn a column wide is 0.7 times as tall, not 0.49).  Enters the style's print
    settings (call it before making the figure)."""
    style = _STYLE.get()
    if style is None:
        return nominal
    if style.rc is None:
        import matplotlib as mpl

        style.rc = mpl.rc_context(_rc(style.width))
        style.rc.__enter__()
    w0, h0 = nominal
    scale = style.width / w0
    return style.width, h0 * (scale if scale >= 1.0 else math.sqrt(scale))


def panel_scale() -> float:
    """How much a panel's nominal height grows at the style's width: 1 up to a page width,
    in proportion beyond it (the text grows the same way)."""
    w = width()
    return 1.0 if w is None else max(1.0, w / WIDTHS["double"])


def columns(n: int, ncols: int) -> int:
    """How many of ``ncols`` panel columns fit the style's width (at least one; every one
    outside :func:`figure_style`): narrow figures stack their panels."""
    w = width()
    if w is None:
        return max(1, min(ncols, n))
    return max(1, min(ncols, n, int(w // MIN_PANEL)))


# -- symbols and units ----------------------------------------------------------------------

#: Mathtext symbol (without the dollars) and words before it, per parameter name.
_PARAMS: dict[str, tuple[str, str | None]] = {
    "R": ("", "R"), "L": ("", "L"), "C": ("", "C"), "V_DC": ("", r"V_\mathrm{DC}"),
    "L_o": ("", "L_o"), "C_o": ("", "C_o"), "r_L": ("", "r_L"), "V_m": ("", "V_m"),
    "omega": ("", r"\omega"), "f": ("", "f"), "R_hat": ("", r"\hat{R}"),
    "L_hat": ("", r"\hat{L}"), "C_hat": ("", r"\hat{C}"), "L_o_hat": ("", r"\hat{L}_o"),
    "C_o_hat": ("", r"\hat{C}_o"), "r_L_hat": ("", r"\hat{r}_L"), "alpha": ("", r"\alpha"),
    "est_periods": ("estimator window", None), "estimator": ("estimator", None),
    "f_s": ("", "f_s"), "t_end": ("", r"t_\mathrm{end}"), "v_C0": ("", "v_C(0)"),
    "i_L0": ("", "i_L(0)"), "i_o0": ("", "i_o(0)"), "start": ("start", None),
    "load": ("load", None), "delay": ("delay", "d"), "dwell": ("dwell", "m"),
    "hysteresis": ("hysteresis", "h"), "noise_v": ("noise on $v_C$", r"\sigma_v"),
    "noise_i": ("noise on $i_L$", r"\sigma_i"), "seed": ("seed", None),
    "k_p": ("", "k_p"), "k_q": ("", "k_q"), "P_star": ("", "P^*"), "Q_star": ("", "Q^*"),
    "f_lpf": ("", r"f_\mathrm{lpf}"), "k_sogi": ("", r"k_\mathrm{SOGI}"),
    "f_droop": ("", r"f_\mathrm{droop}"), "n_inverters": ("inverters", "N"),
    "coordination": ("coordination", None), "share": ("share", None),
    "R_line": ("", r"R_\mathrm{line}"), "L_line": ("", r"L_\mathrm{line}"),
    "t": ("time", "t"),
    "S": ("", "S"), "R_s": ("", "R_s"), "R_1": ("", "R_1"), "C_dc": ("", r"C_\mathrm{dc}"),
    "V_f": ("", "V_f"), "v_dc0": ("", r"v_\mathrm{dc}(0)"), "controller": ("law", None),
    "tau": ("", r"\tau"),
    **{f"I{h}": ("", f"I_{{{h}}}") for h in (3, 5, 7, 9, 11, 13)},
    **{f"phi{h}": ("", rf"\varphi_{{{h}}}") for h in (3, 5, 7, 9, 11, 13)},
}

#: Words (and mathtext) for the stored variables: the metrics and what sweeps add.
_VARIABLES = {
    "tracking_error": "tracking error", "previous_error": "error, period before the last",
    "error_decay_rate": "error decay rate", "rms_error": "RMS error", "thd": "THD",
    "fundamental_error": "fundamental error", "switchings": "switchings",
    "switching_frequency": "switching frequency", "peak_i_L": r"peak $|i_L|$",
    "power": "power", "v_C_final": r"final $v_C$", "i_L_final": r"final $i_L$",
    "predicted_margin": r"$V_m\|\Gamma\|$", "predicted_margin_sampled": r"$V_m\|\Gamma_d\|$",
    "estimated_error_sampled": "estimated fundamental error",
    "certified_error_sampled": "certified bound", "certified_error_window":
    "certified bound over the window", "conservatism": "certified bound / tracking error",
    "certified_region": "certificate",
    "band_error": "band's certified bound", "band_region": "band's certificate",
    "sharing_error": "sharing error", "circulating_current": "circulating current",
    "circulating_rms": "circulating current (RMS)",
    "R_estimated": r"estimated $R$", "L_o_estimated": r"estimated $L_o$",
    "C_o_estimated": r"estimated $C_o$",
    "iec_ratio": "worst ratio to IEC 61000-2-2's levels", "current_thd": r"THD of $i_o$",
    "current_crest_factor": r"crest factor of $i_o$", "peak_deviation": r"peak deviation / $V_m$",
    "recovery_time": "recovery time", "dc_error": "DC error",
    **{f"h{h}": f"$V_{{{h}}} / V_1$" for h in (3, 5, 7, 9, 11, 13)},
}

#: Units in mathtext (others as they are written).
_UNITS = {"ohm": r"$\Omega$", "1/s": r"s$^{-1}$", "uH": "μH", "us": "μs"}
#: Units shown with an SI prefix (1e6 Hz: 1 MHz); the others as numbers (1200 V).
_PREFIXED = ("Hz", "H", "F", "s")
_PREFIXES = {-9: "n", -6: "μ", -3: "m", 0: "", 3: "k", 6: "M", 9: "G"}


def _per_inverter(sym: str, q: int) -> str:
    """``sym`` of inverter ``q + 1``: L -> L_2, r_L -> r_{L,2}, L_\\mathrm{line} ->
    L_{\\mathrm{line},2}."""
    head, sep, sub = sym.partition("_")
    if not sep:
        return f"{sym}_{{{q + 1}}}"
    return f"{head}_{{{sub.strip('{}')},{q + 1}}}"


def _parse(name: str) -> tuple[str, str | None, str]:
    """(words, mathtext symbol or None, suffix) of a parameter name, or ('', None, '')."""
    m = re.fullmatch(r"events\.(\d+)\.(.+)", name)
    if m:
        words, sym, _ = _parse(m.group(2))
        if not words and sym is None:
            return "", None, ""
        return words, sym, f" after event {int(m.group(1)) + 1}"
    base, dot, q = name.partition(".")
    if dot and q.isdigit() and base in _PARAMS:
        words, sym = _PARAMS[base]
        if sym is None:
            return f"{words} of inverter {int(q) + 1}", None, ""
        return words, _per_inverter(sym, int(q)), ""
    if name in _PARAMS:
        words, sym = _PARAMS[name]
        return words, sym, ""
    return "", None, ""


def symbol(name: str) -> str | None:
    """The mathtext symbol of a parameter (``$\\omega$``), or None for a name without one."""
    _, sym, _ = _parse(name)
    return None if sym is None else f"${sym}$"


def units_text(units: str | None) -> str:
    """Units in mathtext where plain text would spell a symbol (``ohm`` -> Omega)."""
    if not units or units == "1":
        return ""
    return _UNITS.get(units, units)


def label(name: str, units: str | None = None) -> str:
    """An axis or colour-scale label: the quantity in mathtext and its units
    (``R`` -> ``$R$ ($\\Omega$)``, ``delay`` -> ``delay $d$ (samples)``, a stored metric
    in words); an unknown name as it is, with its units."""
    words, sym, suffix = _parse(name)
    if not words and sym is None:
        words = _VARIABLES.get(name, name)
    text = " ".join(p for p in (words, None if sym is None else f"${sym}$") if p) + suffix
    u = units_text(units)
    return f"{text} ({u})" if u else text


def _number(value: float, units: str | None) -> str:
    """``value`` with its units, an SI prefix on Hz, H, F and s (``1e6, Hz`` -> 1 MHz)."""
    if units in _PREFIXED and value != 0 and math.isfinite(value):
        e = 3 * math.floor(math.log10(abs(value)) / 3 + 1e-9)
        if units == "s" and 0.1 <= abs(value) < 1.0:  # 0.2 s, not 200 ms
            e = 0
        e = min(max(e, -9), 9)
        mantissa = value / 10.0 ** e
        return f"{mantissa:.4g} {_PREFIXES[e]}{units}"
    u = units_text(units)
    return f"{value:.4g} {u}".strip() if isinstance(value, float) else f"{value} {u}".strip()


def quantity(name: str, value, units: str | None = None) -> str:
    """``name = value units`` for a title: ``$f_s$ = 1 MHz``, ``$R$ = 50 $\\Omega$``,
    ``RL load``.  ``units`` default to the parameter's own (:data:`PARAMETERS`)."""

    info = PARAMETERS.get(name.split(".", 2)[-1] if name.startswith("events.") else name)
    if info is None and isinstance(value, str):  # a group's own words (a comparison's)
        return value
    if units is None and info is not None:
        units = info.unit
    if info is not None and info.choices is not None:
        word = value if isinstance(value, str) else info.choices[int(value)]
        words, _, _ = _parse(name)
        if name == "load":
            return f"{word} load"
        if name == "controller":  # the law's current reference
            return "the paper's law" if word == "model" else f"{word} law"
        return f"{word} law" if name == "coordination" else f"{words} {word}"
    words, sym, suffix = _parse(name)
    what = (f"${sym}$" if sym is not None else words or name) + suffix
    if isinstance(value, list | tuple) and value and all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in value):
        # a batch's values: one unit (the largest value's prefix) for them all
        text = _number(float(max(value, key=abs)), units)
        scale_text = text.split(" ", 1)
        unit = scale_text[1] if len(scale_text) > 1 else ""
        factor = float(max(value, key=abs)) / float(scale_text[0]) if float(
            scale_text[0]) else 1.0
        return f"{what} = " + ", ".join(f"{v / factor:.4g}" for v in value) + (
            f" {unit}" if unit else "")
    if isinstance(value, bool) or not isinstance(value, int | float):
        return f"{what} = {value}"
    return f"{what} = {_number(float(value), units)}"


def title(what: str, *parts: str, width_in: float | None = None) -> str:
    """A figure's title: what it shows, then its key parameters (``parts``, each one
    :func:`quantity`), wrapped at the commas to fit ``width_in`` inches (default the style's
    width; none outside it)."""
    parts = [p for p in parts if p]
    if not parts:
        return what
    text = f"{what}: " + ", ".join(parts)
    w = width_in if width_in is not None else width()
    if w is None:
        return text
    # about 0.55 em per character (mathtext markup counted half: it is mostly hidden), in
    # the style's title size, or matplotlib's own outside the style
    size = _rc(w)["figure.titlesize"]
    if width() is None:
        import matplotlib
        from matplotlib.font_manager import FontProperties

        size = FontProperties(size=matplotlib.rcParams["figure.titlesize"]).get_size_in_points()
    per_line = max(20, int(w * 72 / (0.55 * size)))
    lines, line = [], f"{what}: "
    for i, p in enumerate(parts):
        piece = p + ("," if i < len(parts) - 1 else "")
        shown = len(re.sub(r"\\[a-zA-Z]+|[${}_^]", "", line + piece))
        if shown > per_line and line.strip():
            lines.append(line.rstrip())
            line = ""
        line += piece + " "
    lines.append(line.rstrip())
    return "\n".join(lines)


# -- legends ----------------------------------------------------------------------------------

#: How a legend is kept off the data: the loc and anchor of :func:`legend_outside`.
LEGEND_OUTSIDE = "outside lower center"


def legend_outside(fig, axes=None, *, ncols: int | None = None, **kw):
    """One legend for ``fig``, below every axes (outside the data), with each label of
    ``axes`` (default: every axes of the figure, twins included) once.  A figure without
    constrained layout gets it to the right of its last axes instead.  Returns the
    legend, or None when nothing is labelled."""
    handles, labels = [], []
    for ax in (fig.axes if axes is None else axes):
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab and not lab.startswith("_") and lab not in labels:
                handles.append(h)
                labels.append(lab)
    if not handles:
        return None
    kw.setdefault("frameon", False)
    engine = fig.get_layout_engine()
    from matplotlib.layout_engine import ConstrainedLayoutEngine

    if not isinstance(engine, ConstrainedLayoutEngine):
        ax = (fig.axes if axes is None else axes)[-1]
        return ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.02, 1.0),
                         borderaxespad=0.0, **kw)
    if ncols is None:
        import matplotlib as mpl
        from matplotlib.font_manager import FontProperties

        size = FontProperties(size=kw.get("fontsize", mpl.rcParams["legend.fontsize"]))
        size = size.get_size_in_points()
        shown = [len(re.sub(r"\\[a-zA-Z]+|[${}_^]", "", lab)) for lab in labels]
        entry = (max(shown) * 0.52 * size + 40.0) / 72.0  # text, handle and spacing (in)
        ncols = max(1, min(len(labels), int(fig.get_figwidth() // entry)))
    return fig.legend(handles, labels, loc=LEGEND_OUTSIDE, ncols=ncols, **kw)


# -- ticks ------------------------------------------------------------------------------------

def plain_log_ticks(*axes) -> None:
    """Label log-scaled axes (``ax.xaxis``, ``ax.yaxis``, a colour bar's ``cbar.ax.yaxis``)
    with plain numbers from 0.001 to 10000 (0.4, 1, 20, not 4 x 10^-1), powers of ten in
    mathtext beyond; minor ticks labelled as matplotlib would (when the axis spans about a
    decade or less).  Axes that are not log-scaled are left alone."""
    from matplotlib.ticker import LogFormatter

    class Plain(LogFormatter):
        def _num_to_string(self, x, vmin, vmax):
            if 1e-3 <= abs(x) < 1e4:
                return f"{x:g}"
            e = math.log10(abs(x))
            return f"$10^{{{round(e)}}}$" if abs(e - round(e)) < 1e-9 else f"{x:.0e}"

    for axis in axes:
        if axis.get_scale() != "log":
            continue
        axis.set_major_formatter(Plain())
        axis.set_minor_formatter(Plain(labelOnlyBase=False))
