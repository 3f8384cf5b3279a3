"""Rendering of the evaluation numbers: Markdown and LaTeX (booktabs) tables with the same content, cell formatting
in the paper's style, and the grouped bar chart of the real-robot figure (paper Fig. 4). No statistics here.

A table is a header (column names) and rows, each a dict keyed by column name or a sequence in column order; cells
are strings (format numbers with `format_cell` / `format_p` first) or numbers. Optional `groups` put a spanning
row over the header (the paper's NAV / MAN panels): LaTeX gets \\multicolumn and \\cmidrule, Markdown, which has
no spans, prefixes the column names ("NAV: Full").

>>> header = ["Method", "Ratio %"]
>>> rows = [{"Method": "vanilla", "Ratio %": format_cell(31.35, 9.33, (16.8, 53.4), signed=True)},
...         {"Method": "EGR", "Ratio %": bold(format_cell(15.83, 4.66, (8.0, 26.3), signed=True, marker="*"))}]
>>> print(markdown_table(header, rows))
| Method  |                           Ratio % |
|:--------|----------------------------------:|
| vanilla |      +31.35 ± 9.33 [+16.8, +53.4] |
| EGR     | **+15.83 ± 4.66 [+8.0, +26.3]\\*** |
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from egr_ms.analysis.stats import relative_gain, significance_marker

Row = Mapping[str, object] | Sequence[object]

_LATEX_SPECIAL = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
}
_LATEX_SPECIAL_RE = re.compile("|".join(re.escape(c) for c in _LATEX_SPECIAL))
_MARKER_RE = re.compile(r"(\*{1,3})$")

# Fig. 4's colours: baselines grey, EGR teal.
_BASELINE_GREYS = ("0.55", "0.72", "0.40", "0.85")
_OURS_COLOUR = "#1f9e96"


class Bold(str):
    """A cell rendered bold (the paper bolds the best value per column): **x** in Markdown, \\textbf{x} in LaTeX."""


def bold(text: str) -> Bold:
    return Bold(text)


def format_number(x: float, digits: int = 2, signed: bool = False) -> str:
    """x with `digits` decimals, a leading + when signed and x >= 0, "n/a" for nan.

    >>> format_number(31.349, 2, signed=True), format_number(-0.5, 1, signed=True), format_number(float("nan"))
    ('+31.35', '-0.5', 'n/a')
    """
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "n/a"
    return f"{x:+.{digits}f}" if signed else f"{x:.{digits}f}"


def mse_digits(mean: float) -> int:
    """Decimals for an MSE cell: 4 as the paper prints, more below 1e-3 so that 3 significant digits show (touch
    slides' MSEs are about 2e-5, which 4 decimals print as 0.0000).

    >>> mse_digits(0.0616), mse_digits(2.57e-5), mse_digits(0.0)
    (4, 7, 4)
    """
    if not mean or not math.isfinite(mean) or abs(mean) >= 1e-3:
        return 4
    return 2 - math.floor(math.log10(abs(mean)))


def format_mse(mean: float, se: float | None = None) -> str:
    """'mean ± SE' of an MSE with ``mse_digits`` decimals.

    >>> format_mse(0.0616, 0.0105), format_mse(2.57e-5)
    ('0.0616 ± 0.0105', '0.0000257')
    """
    return format_cell(mean, se, digits=mse_digits(mean))


def format_ci(ci: tuple[float, float], digits: int = 1, signed: bool = False) -> str:
    """'[lo, hi]' as the paper prints intervals.

    >>> format_ci((0.5457, 0.8193), 2)
    '[0.55, 0.82]'
    """
    lo, hi = ci
    return f"[{format_number(lo, digits, signed)}, {format_number(hi, digits, signed)}]"


def format_cell(
    mean: float,
    se: float | None = None,
    ci: tuple[float, float] | None = None,
    digits: int = 2,
    ci_digits: int | None = None,
    signed: bool = False,
    marker: str = "",
) -> str:
    """'mean ± SE [lo, hi]marker' as in the paper's appendix tables; se and ci are optional.

    The paper prints intervals with one decimal fewer than the mean (+31.35 ± 9.33 [+16.8, +53.4]; 0.249 ± 0.049
    [0.16, 0.35]), the default for ci_digits. marker is a significance marker, see stats.significance_marker.

    >>> format_cell(0.249, 0.049, (0.16, 0.35), digits=3)
    '0.249 ± 0.049 [0.16, 0.35]'
    >>> format_cell(16.53, 4.21, marker="**"), format_cell(0.0616)
    ('16.53 ± 4.21**', '0.06')
    """
    text = format_number(mean, digits, signed)
    if se is not None:
        text += f" ± {format_number(se, digits)}"
    if ci is not None:
        text += " " + format_ci(ci, max(digits - 1, 0) if ci_digits is None else ci_digits, signed)
    return text + marker


def format_fraction(k: int, n: int) -> str:
    """'k/n (pct%)' for a count of n (e.g. segments where a policy beats a baseline); "n/a" when n is 0.

    >>> format_fraction(3, 4), format_fraction(0, 0)
    ('3/4 (75%)', 'n/a')
    """
    return f"{k}/{n} ({100 * k / n:.0f}%)" if n else "n/a"


def join_and(words: Sequence[str]) -> str:
    """Words as prose lists them.

    >>> join_and(["a"]), join_and(["a", "b"]), join_and(["a", "b", "c"])
    ('a', 'a and b', 'a, b and c')
    """
    return " and ".join(w for w in (", ".join(words[:-1]), *words[-1:]) if w)


def format_mde(mde: float) -> str:
    """A minimal detectable effect in points; "n/a" where it is nan (below two segments, or no spread).

    >>> format_mde(4.26), format_mde(float("nan"))
    ('4.3', 'n/a')
    """
    return "n/a" if math.isnan(mde) else f"{mde:.1f}"


def format_p(p: float, digits: int = 4, marker: str | None = None) -> str:
    """A p-value with `digits` decimals and its marker (computed from p unless given), as the significance tables.

    >>> format_p(0.02614), format_p(0.0606), format_p(3e-6)
    ('0.0261*', '0.0606', '0.0000***')
    """
    if marker is None:
        marker = significance_marker(p)
    return format_number(p, digits) + marker


def _text(v: object) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, float | np.floating):
        return format_number(float(v), 4) if math.isfinite(v) else "n/a"
    return str(v)


def _cells(header: Sequence[str], rows: Sequence[Row]) -> list[list[object]]:
    out = []
    for i, row in enumerate(rows):
        if isinstance(row, Mapping):
            missing = [h for h in header if h not in row]
            if missing:
                raise ValueError(f"row {i} lacks columns {missing}; it has {list(row)}")
            out.append([row[h] for h in header])
        else:
            if len(row) != len(header):
                raise ValueError(f"row {i} has {len(row)} cells for {len(header)} columns {list(header)}")
            out.append(list(row))
    return out


def _check_align(align: str | None, n: int) -> str:
    # Labels left, numbers right unless told otherwise.
    align = "l" + "r" * (n - 1) if align is None else align
    if len(align) != n or set(align) - set("lrc"):
        raise ValueError(f"align must be {n} letters of l, r, c; got {align!r}")
    return align


def _check_groups(groups: Sequence[tuple[str, int]] | None, n: int) -> None:
    if groups is not None and sum(span for _, span in groups) != n:
        raise ValueError(f"group spans {[s for _, s in groups]} must add up to the {n} columns")


def _md_escape(v: object) -> str:
    s = _text(v).replace("|", r"\|")
    if not isinstance(v, Bold):
        return s
    # Inside bold, the markers' asterisks would close the emphasis; escape them there only.
    return "**" + s.replace("*", r"\*") + "**"


def markdown_table(
    header: Sequence[str],
    rows: Sequence[Row],
    align: str | None = None,
    groups: Sequence[tuple[str, int]] | None = None,
) -> str:
    """A GitHub Markdown table, columns padded to equal width; align is one letter l / r / c per column
    (default: first column left, the rest right); groups [(label, span), ...] prefix the grouped column names."""
    align = _check_align(align, len(header))
    _check_groups(groups, len(header))
    names = list(header)
    if groups is not None:
        labels = [label for label, span in groups for _ in range(span)]
        names = [f"{g}: {h}" if g else h for g, h in zip(labels, names, strict=True)]
    body = [[_md_escape(c) for c in row] for row in _cells(header, rows)]
    widths = [max(3, len(h), *(len(r[j]) for r in body)) for j, h in enumerate(names)]

    def line(cells: Sequence[str]) -> str:
        padded = [c.ljust(w) if a == "l" else c.rjust(w) if a == "r" else c.center(w) for c, w, a in
                  zip(cells, widths, align, strict=True)]
        return "| " + " | ".join(padded) + " |"

    # Each rule cell spans the padded width w + 2; colons replace the outer dashes on the aligned sides.
    rule = "|" + "|".join(
        (":" if a in "lc" else "-") + "-" * w + (":" if a in "rc" else "-") for a, w in zip(align, widths, strict=True)
    ) + "|"
    return "\n".join([line(names), rule, *(line(r) for r in body)])


def latex_escape(text: str) -> str:
    """Text made safe for LaTeX: specials escaped, ± as $\\pm$, trailing significance markers as superscripts.

    >>> print(latex_escape("+5.07 ± 2.67 [+0.4, +10.9]**"), latex_escape("Ratio % (n_seg)"))
    +5.07 $\\pm$ 2.67 [+0.4, +10.9]$^{**}$ Ratio \\% (n\\_seg)
    """
    m = _MARKER_RE.search(text)
    body, marker = (text[: m.start()], f"$^{{{m.group(1)}}}$") if m else (text, "")
    body = _LATEX_SPECIAL_RE.sub(lambda k: _LATEX_SPECIAL[k.group(0)], body)
    return body.replace("±", r"$\pm$") + marker


def _tex(v: object) -> str:
    s = latex_escape(_text(v))
    return rf"\textbf{{{s}}}" if isinstance(v, Bold) else s


def latex_table(
    header: Sequence[str],
    rows: Sequence[Row],
    caption: str,
    label: str,
    align: str | None = None,
    groups: Sequence[tuple[str, int]] | None = None,
) -> str:
    """A booktabs table (\\toprule / \\midrule / \\bottomrule, caption above) with the cells of `markdown_table`.

    caption is LaTeX source, passed as is; label is the \\label key. Needs \\usepackage{booktabs}.

    >>> groups = [("", 1), ("MAN", 1)]
    >>> print(latex_table(["Method", "SR"], [["EGR", "16.39 ± 4.10"]], "Suite 2.", "tab:s2", groups=groups))
    \\begin{table}[t]
    \\centering
    \\caption{Suite 2.}
    \\label{tab:s2}
    \\begin{tabular}{lr}
    \\toprule
     & \\multicolumn{1}{c}{MAN} \\\\
    \\cmidrule(lr){2-2}
    Method & SR \\\\
    \\midrule
    EGR & 16.39 $\\pm$ 4.10 \\\\
    \\bottomrule
    \\end{tabular}
    \\end{table}
    """
    align = _check_align(align, len(header))
    _check_groups(groups, len(header))
    lines = [r"\begin{table}[t]", r"\centering", rf"\caption{{{caption}}}", rf"\label{{{label}}}",
             rf"\begin{{tabular}}{{{align}}}", r"\toprule"]
    if groups is not None:
        spans, rules, col = [], [], 1
        for g, span in groups:
            spans.append(rf"\multicolumn{{{span}}}{{c}}{{{latex_escape(g)}}}" if g else " & ".join([""] * span))
            if g:
                rules.append(rf"\cmidrule(lr){{{col}-{col + span - 1}}}")
            col += span
        lines += [" & ".join(spans) + r" \\", " ".join(rules)] if rules else []
    lines += [" & ".join(latex_escape(h) for h in header) + r" \\", r"\midrule"]
    lines += [" & ".join(_tex(c) for c in row) + r" \\" for row in _cells(header, rows)]
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines)


def _replace_atomically(path: str | os.PathLike, write: Callable[[Path], object]) -> Path:
    # A reader (or a crashed run) never sees half a file: write beside the target, then rename over it.
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def write_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write text (a rendered table) to path through a temporary file and os.replace; returns the path."""
    return _replace_atomically(path, lambda tmp: tmp.write_text(text))


def bar_chart(
    path: str | os.PathLike,
    groups: Sequence[str],
    methods: Sequence[str],
    values: Sequence[Sequence[float]] | np.ndarray,
    errors: Sequence[Sequence[float]] | np.ndarray | None = None,
    title: str = "",
    ylabel: str = "",
    ours: str | None = None,
) -> Path:
    """Grouped bars as the paper's real-robot figure: one group per regime, one bar per method, error bars, and the
    relative gain of `ours` (default: the last method, EGR) over the best other method above each group.

    values and errors are (n_groups, n_methods); higher is better (a success rate). The image format follows the
    file suffix (PNG by default); written atomically. Returns the path.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # Agg without pyplot: no global backend state
    from matplotlib.figure import Figure

    v = np.asarray(values, dtype=np.float64)
    e = np.zeros_like(v) if errors is None else np.asarray(errors, dtype=np.float64)
    if v.shape != (len(groups), len(methods)) or e.shape != v.shape:
        raise ValueError(f"values {v.shape} and errors {e.shape} must be (groups, methods) = "
                         f"({len(groups)}, {len(methods)})")
    ours = methods[-1] if ours is None else ours
    if ours not in methods:
        raise ValueError(f"unknown method {ours!r}; choose from {', '.join(methods)}")
    k = list(methods).index(ours)
    others = [j for j in range(len(methods)) if j != k]

    fig = Figure(figsize=(max(4.0, 0.45 * len(groups) * len(methods) + 1.5), 3.2), dpi=150)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    x, width = np.arange(len(groups)), 0.8 / len(methods)
    greys = iter(_BASELINE_GREYS * len(methods))
    for j, name in enumerate(methods):
        ax.bar(x + (j - (len(methods) - 1) / 2) * width, v[:, j], width, yerr=e[:, j], capsize=3, label=name,
               color=_OURS_COLOUR if j == k else next(greys), edgecolor="black", linewidth=0.5)
    top = float(np.nanmax(v + e)) if np.isfinite(v + e).any() else 1.0
    top = top if top > 0 else 1.0
    for i in range(len(groups)):
        if not others:
            break
        gain = relative_gain(v[i, k], float(np.nanmax(v[i, others])))
        if math.isfinite(gain):
            ax.text(x[i], np.nanmax(v[i] + e[i]) + 0.03 * top, f"{gain:+.0%}", ha="center", va="bottom", fontsize=8)
    ax.set_xticks(x, list(groups))
    ax.set_ylim(0, 1.3 * top)  # headroom for the gain labels and the legend
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8, frameon=False, loc="upper right", ncols=len(methods))
    ax.spines[["top", "right"]].set_visible(False)
    fig.tight_layout()

    fmt = Path(path).suffix.lstrip(".") or "png"
    return _replace_atomically(path, lambda tmp: fig.savefig(tmp, format=fmt))


def curve_columns(columns: Sequence[str]) -> list[str]:
    """The metrics.csv columns ``training_curves`` draws: every loss (``loss`` aside, the sum: ``L_*`` columns,
    whichever a method logs) and the learning rate.

    >>> curve_columns(["step", "loss", "L_flow", "L_l1", "grad_norm", "lr"])
    ['L_flow', 'L_l1', 'lr']
    """
    return [c for c in columns if c.startswith("L_")] + (["lr"] if "lr" in columns else [])


def read_metrics(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """A training run's ``metrics.csv`` as columns (float; blank cells NaN)."""
    import csv

    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{path} has no logged steps")
    return {k: np.array([float(r[k]) if r[k] not in ("", None) else np.nan for r in rows]) for k in rows[0]}


def training_curves(path: str | os.PathLike, runs: Mapping[str, str | os.PathLike], smooth: int = 10) -> Path:
    """One panel per loss column any run logs (``curve_columns``, in the runs' order) and the learning rate against
    the step, one line per run (name -> its metrics.csv).

    Losses are drawn on a log scale as a running mean over ``smooth`` logged rows (the raw rows are one batch
    each); a method without a metric (vanilla has no L_inv) draws nothing in that panel. Written atomically."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not runs:
        raise ValueError("training_curves needs at least one run")
    metrics = {name: read_metrics(csv_path) for name, csv_path in runs.items()}
    keys = list(dict.fromkeys(k for m in metrics.values() for k in curve_columns(list(m))))
    keys = [k for k in keys if k != "lr"] + ["lr"] * any("lr" in m for m in metrics.values())
    fig = Figure(figsize=(3.2 * len(keys), 3.0), dpi=120)
    FigureCanvasAgg(fig)
    axes = np.atleast_1d(fig.subplots(1, len(keys)))
    for i, (name, m) in enumerate(metrics.items()):
        for ax, key in zip(axes, keys, strict=True):
            y = m.get(key)
            if y is None or not np.isfinite(y).any() or (key != "lr" and not np.nanmax(y) > 0):
                continue
            if key != "lr" and smooth > 1 and len(y) >= smooth:
                y = np.convolve(np.nan_to_num(y), np.ones(smooth) / smooth, mode="valid")
            ax.plot(m["step"][len(m["step"]) - len(y):], y, label=name, linewidth=1, color=f"C{i}")  # one per run
    for ax, key in zip(axes, keys, strict=True):
        ax.set_title(key)
        ax.set_xlabel("step")
        if key != "lr" and ax.lines:
            ax.set_yscale("log")
        ax.spines[["top", "right"]].set_visible(False)
    axes[0].legend(fontsize=7, frameon=False)  # every run draws L_flow
    fig.tight_layout()
    fmt = Path(path).suffix.lstrip(".") or "png"
    return _replace_atomically(path, lambda tmp: fig.savefig(tmp, format=fmt))
