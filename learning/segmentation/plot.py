"""The segmentation figure in the style of the seed paper's: per series a bar coloured by primitive (one colour per
primitive everywhere) above the data, with the segment boundaries drawn on the data (PNG, matplotlib Agg)."""

from __future__ import annotations

import os

import numpy as np


def primitive_colours(n: int) -> list:
    import matplotlib
    cmap = matplotlib.colormaps["tab20" if n > 10 else "tab10"]
    return [cmap(k % cmap.N) for k in range(max(n, 1))]


def plot_segmentation(series: list[np.ndarray], labels: list[np.ndarray], path: str | os.PathLike,
                      titles: list[str] | None = None, channel_names: list[str] | None = None) -> None:
    """Write the figure to `path` (PNG). series: raw (T_i, d) arrays; labels: per-row primitive ids."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    n = len(series)
    n_prim = int(max(int(lab.max()) for lab in labels)) + 1
    colours = primitive_colours(n_prim)
    fig, axes = plt.subplots(2 * n, 1, figsize=(11, 2.3 * n + 0.8), sharex=False,
                             gridspec_kw={"height_ratios": [0.25, 1.0] * n})
    axes = np.atleast_1d(axes)
    for i, (y, lab) in enumerate(zip(series, labels)):
        bar, ax = axes[2 * i], axes[2 * i + 1]
        T = lab.size
        bar.imshow(lab[None, :], aspect="auto", interpolation="nearest",
                   cmap=matplotlib.colors.ListedColormap(colours[:n_prim]), vmin=-0.5, vmax=n_prim - 0.5,
                   extent=(-0.5, T - 0.5, 0, 1))
        bar.set_yticks([])
        bar.set_xticks([])
        bar.set_title(titles[i] if titles else f"series {i}", fontsize=9, loc="left")
        ax.plot(np.arange(y.shape[0]), y, linewidth=0.8)
        for b in np.flatnonzero(np.diff(lab)) + 1:
            ax.axvline(b - 0.5, color="k", linewidth=0.6, alpha=0.6)
        ax.set_xlim(-0.5, T - 0.5)
        ax.set_ylabel("value", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[-1].set_xlabel("row")
    handles = [Patch(color=colours[k], label=f"primitive {k}") for k in range(n_prim)]
    fig.legend(handles=handles, loc="lower center", ncol=min(n_prim, 8), fontsize=7, frameon=False)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path, format="png", dpi=110)
    plt.close(fig)
