"""The report's figures: one colour and name per method, panels at most ``MAX_COLS`` a row, one legend
outside the plots, and saving as PNG + PDF with the panel layout beside them (``NAME.layout.json``)."""
from __future__ import annotations

import json
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd

from ebtl_core.methods.registry import BUILTIN

#: one colour per method, the same in every figure
METHOD_COLORS = {**dict(zip(BUILTIN, ["#7f7f7f", "#1f77b4", "#9467bd", "#8c564b", "#2ca02c", "#d62728"])),
                 "ebtl_auto": "#e377c2"}
METHOD_NAMES = {"none": "No transfer", "aa": "Action advising", "finetune": "Fine-tuning",
                "ksrl": "Kickstarting", "jsrl": "JumpStart RL", "ebtl": "EBTL", "ebtl_auto": "EBTL-auto"}
#: the energy histograms' three parts: label and colour (the energy item and the setups figure), in
#: colours no method has: the setups figure shows both
ENERGY_PARTS = (("source: teacher's training states", "#17becf"), ("target: familiar (shared sub-task)", "#ff7f0e"),
                ("target: unfamiliar", "#bcbd22"))



def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _panel_title(teacher: str) -> str:
    """A teacher panel's title, wrapped: pooled teachers' labels are longer than a panel is wide."""
    return textwrap.fill(f"teacher {teacher}", 60)


#: the most panels a figure puts side by side (more wrap to the next row)
MAX_COLS = 3


def _panels(n: int, width: float = 5.2, height: float = 3.6, sharey: bool = False):
    """A figure of ``n`` panels, at most ``MAX_COLS`` a row: (fig, the n axes in reading order)."""
    plt = _plt()
    cols = min(MAX_COLS, max(1, n))
    rows = -(-max(1, n) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(width * cols, height * rows), squeeze=False, sharey=sharey)
    flat = list(axes.flat)
    for ax in flat[n:]:
        ax.set_visible(False)
    fig._ebtl_layout = {"panels": n, "rows": rows, "cols": cols}
    return fig, flat[:max(1, n)]


def _legend_below(fig, axes, fontsize: float = 7, ncol: int | None = None) -> None:
    """One legend for the whole figure, under its panels (never over a plot): every label of ``axes`` once."""
    handles: dict[str, object] = {}
    for ax in axes:
        for h, label in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(label, h)
    if not handles:
        return
    ncol = ncol or min(len(handles), 2 * getattr(fig, "_ebtl_layout", {}).get("cols", 1) + 1)
    fig.legend(list(handles.values()), list(handles), loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=ncol,
               fontsize=fontsize, frameon=False)


def _layout(fig) -> dict:
    """Panels per row and rows of a figure: what ``_panels`` made, else its visible axes' positions
    (colour bars aside)."""
    if hasattr(fig, "_ebtl_layout"):
        return fig._ebtl_layout
    axes = [ax for ax in fig.axes if ax.get_visible() and ax.get_label() != "<colorbar>"]
    xs = {round(ax.get_position().x0, 3) for ax in axes}
    ys = {round(ax.get_position().y0, 3) for ax in axes}
    return {"panels": len(axes), "rows": len(ys), "cols": len(xs)}


def _save(fig, out_dir: Path, stem: str) -> Path:
    """``stem``.png and .pdf (tight around every label and legend), and ``stem``.layout.json: how many
    panels the figure has and how many a row (what tests/test_report_page.py checks)."""
    plt = _plt()
    out_dir.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    title = getattr(fig, "_suptitle", None)
    if title is not None and title.get_text():   # tight_layout leaves the figure's title out: panels below it
        box = title.get_window_extent(fig.canvas.get_renderer())
        fig.tight_layout(rect=(0, 0, 1, box.y0 / fig.bbox.height - 0.004))
    png = out_dir / f"{stem}.png"
    fig.savefig(png, dpi=130, metadata={"Software": None}, bbox_inches="tight")   # no timestamps or versions:
    fig.savefig(out_dir / f"{stem}.pdf", metadata={"CreationDate": None, "Creator": None},   # same runs, same bytes
                bbox_inches="tight")
    (out_dir / f"{stem}.layout.json").write_text(json.dumps(_layout(fig)), encoding="utf-8")
    plt.close(fig)
    return png


def _steps_axis(ax) -> None:
    from matplotlib.ticker import FuncFormatter

    def fmt(x, _):
        return f"{x / 1e6:g}M" if abs(x) >= 1e6 else f"{x / 1e3:g}K" if abs(x) >= 1e3 else f"{x:g}"
    ax.xaxis.set_major_formatter(FuncFormatter(fmt))
    ax.set_xlabel("env steps")


def method_name(method: str) -> str:
    return METHOD_NAMES.get(method, method)


def color(method: str):
    return METHOD_COLORS.get(method, None)


def _yerr(g: pd.DataFrame, value: str):
    return np.nan_to_num([g[f"{value}_mean"] - g[f"{value}_mean_low"], g[f"{value}_mean_high"] - g[f"{value}_mean"]])
