"""The report's matplotlib (Agg, no display) and how a figure becomes a PNG beside accuracy.md."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402,F401  (sections use matplotlib.ticker)

__all__ = ["matplotlib", "plt", "save"]


def save(fig, out: Path, name: str) -> str:
    """Write ``fig`` to ``out/name`` and close it; the name, for the Markdown link."""
    fig.savefig(out / name, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return name
