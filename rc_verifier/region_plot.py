"""The PNG of a region paving: green verified boxes, red falsified boxes and points, grey undecided, the current gains.

Draws the first two swept parameters (one parameter: boxes as bars along a line). With more than two,
each box is drawn by its extent in the first two, so overlapping boxes are expected; the JSON holds all.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .core.errors import InputError

COLOURS = {"verified": "#2e9e44", "falsified": "#d62728", "undecided": "#b0b0b0"}


def plot_region(region: Mapping[str, Any], path: str | Path) -> Path:
    """Write the PNG (matplotlib, Agg backend); returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch, Rectangle

    names = list(region.get("ranges") or {})
    if not names:
        raise InputError("region plot: the region has no swept parameters")
    out = Path(path)
    if out.parent and not out.parent.exists():
        raise InputError(f"--plot: the folder {str(out.parent)!r} does not exist")
    x = names[0]
    y = names[1] if len(names) > 1 else None
    rx = region["ranges"][x]
    ry = region["ranges"][y] if y else [0.0, 1.0]
    fig, ax = plt.subplots(figsize=(6.4, 5.6) if y else (7.0, 2.4), dpi=120)
    for box in region.get("boxes", []):
        px = box["params"][x]
        py = box["params"][y] if y else ry
        ax.add_patch(Rectangle((px[0], py[0]), px[1] - px[0], py[1] - py[0], facecolor=COLOURS[box["verdict"]],
                               edgecolor="white", linewidth=0.6, alpha=0.9))
    pts = [b["point"] for b in region.get("boxes", []) if b["verdict"] == "falsified" and b.get("point")]
    if pts:
        ax.scatter([p[x] for p in pts], [p[y] if y else 0.5 for p in pts], marker="x", color="#7a0000", s=22, linewidths=1.2,
                   zorder=3, clip_on=False, label="witness point")
    current = region.get("current") or {}
    if x in current and (y is None or y in current):
        ax.scatter([current[x]], [current[y] if y else 0.5], marker="*", color="black", s=140, zorder=4,
                   clip_on=False, label="current gains")
    ax.set_xlim(rx[0], rx[1])
    ax.set_ylim(ry[0], ry[1])
    ax.set_xlabel(x)
    if y:
        ax.set_ylabel(y)
    else:
        ax.set_yticks([])
    inputs = ", ".join(f"{k} ∈ [{v[0]:g}, {v[1]:g}]" for k, v in (region.get("inputs") or {}).items())
    c = region.get("counts", {})
    title = (f"{region.get('problem')}: {inputs}\ncertified {100 * region.get('certified_fraction', 0):.1f} % "
             f"({c.get('verified', 0)} verified, {c.get('falsified', 0)} falsified, {c.get('undecided', 0)} undecided boxes)")
    if region.get("partial"):
        title += " PARTIAL"
    ax.set_title(title, fontsize=9)
    handles = [Patch(color=COLOURS[v], label=v) for v in ("verified", "falsified", "undecided")]
    extra, labels = ax.get_legend_handles_labels()
    ax.legend(handles=handles + extra, labels=[h.get_label() for h in handles] + labels, fontsize=7, loc="upper right",
              framealpha=0.85)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out


__all__ = ["plot_region"]
