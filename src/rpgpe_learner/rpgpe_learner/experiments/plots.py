"""The experiments' figures: learning curves per group (median over seeds, each seed thin)
with the mean policy's return below (:func:`plot_experiment`), and the same in columns of
groups side by side (:func:`plot_columns`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from rpgpe_learner.experiments.protocol import (
    METHOD_COLOUR,
    METHOD_LABEL,
    PAPER_LEARNING_RATE,
    RunSpec,
)


def plot_experiment(
    experiment: str, title: str, specs: list[RunSpec], rows: list[dict[str, Any]], png: Path
) -> Path:
    """Per group: the median over seeds of the iteration's mean return (thick) and each seed
    (thin) against trials; below, the mean policy's return per seed with its successes.
    Groups are methods (their colours and labels), or for ``fig5`` values of S (a colour
    scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    group_names = list(dict.fromkeys(s.group for s in specs))
    many = len(group_names) > 6
    fig, (ax, ax2) = plt.subplots(
        2, 1, figsize=(8, 7.5), sharex=True, gridspec_kw={"height_ratios": [1, 1]}
    )
    cmap = plt.get_cmap("turbo" if experiment == "fig5" else "tab10")
    for k, g in enumerate(group_names):
        runs = [s.name for s in specs if s.group == g]
        method = next(s.method for s in specs if s.group == g)
        if experiment == "fig5" or experiment == "ablation":
            colour: Any = cmap(k / max(1, len(group_names) - 1) if experiment == "fig5" else k)
            label = g
        else:
            colour = METHOD_COLOUR.get(method)
            label = METHOD_LABEL.get(method, g)
        curves, pol = [], []
        for n in runs:
            rs = [r for r in rows if r["run"] == n and r["mean_return"] is not None]
            curves.append(([r["trials"] for r in rs], [r["mean_return"] for r in rs]))
            ev = [r for r in rows if r["run"] == n and r["mean_policy_return"] is not None]
            pol.append(
                (
                    [r["trials_before"] for r in ev],
                    [r["mean_policy_return"] for r in ev],
                    [bool(r["mean_policy_success"]) for r in ev],
                )
            )
        # the median over the runs that went the whole way; a run that diverged (its
        # curve ends early) is drawn alone, ending in an x
        full = max(len(c[0]) for c in curves)
        whole = [c for c in curves if len(c[0]) == full]
        ended = len(curves) - len(whole)
        if ended:
            label += f" ({ended} of {len(curves)} diverged: x)"
        if full:
            x = np.asarray(whole[0][0], dtype=float)
            y = np.array([c[1] for c in whole], dtype=float)
            ax.plot(x, np.median(y, axis=0), color=colour, label=label, lw=1.8)
        for c in curves:
            if not many or len(c[0]) < full:
                ax.plot(c[0], c[1], color=colour, lw=0.5, alpha=0.35)
            if len(c[0]) < full and c[0]:
                ax.plot(c[0][-1:], c[1][-1:], "x", color=colour, ms=7)
        if not many:
            for xs, ys, ok in pol:
                ax2.plot(xs, ys, color=colour, lw=0.7, alpha=0.6)
                xs_a, ys_a = np.asarray(xs), np.asarray(ys, dtype=float)
                hit = np.asarray(ok, dtype=bool)
                ax2.plot(xs_a[hit], ys_a[hit], "o", color=colour, ms=2.5)
        else:
            n_ev = min(len(p[0]) for p in pol)
            if n_ev and not ended:
                yp = np.array([p[1][:n_ev] for p in pol], dtype=float)
                ax2.plot(pol[0][0][:n_ev], np.median(yp, axis=0), color=colour, lw=1.4)
    if any(s.overrides.get("variant") == "paper" for s in specs):
        title += f"\nthe paper variant: eq. 4-7 as written, epsilon {PAPER_LEARNING_RATE:g}"
    n_seeds = len(specs) // len(group_names)
    ax.set_title(
        title + f"\nthick: median over {n_seeds} seeds" + ("" if many else "; thin: each seed"),
        fontsize=10,
    )
    ax.set_ylabel("mean return of the iteration's trials")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2 if many else 1, loc="lower right")
    ax2.set_ylabel(
        "return of the mean policy\n(dots: it succeeds)"
        if not many
        else "return of the mean policy\n(median over seeds)"
    )
    ax2.set_xlabel("trials")
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


def run_curves(rows: list[dict[str, Any]], run: str) -> tuple[list[Any], ...]:
    """(trials, mean return) of the iterations and (trials before, return, success) of the
    mean-policy evaluations of one run."""
    rs = [r for r in rows if r["run"] == run and r["mean_return"] is not None]
    ev = [r for r in rows if r["run"] == run and r["mean_policy_return"] is not None]
    return (
        [r["trials"] for r in rs],
        [r["mean_return"] for r in rs],
        [r["trials_before"] for r in ev],
        [r["mean_policy_return"] for r in ev],
        [bool(r["mean_policy_success"]) for r in ev],
    )


def plot_columns(
    columns: list[list[str]],
    titles: list[str],
    specs: list[RunSpec],
    rows: list[dict[str, Any]],
    title: str,
    png: Path,
) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(
        2, len(columns), figsize=(4.2 * len(columns), 7), sharex=True, sharey="row", squeeze=False
    )
    palette = plt.get_cmap("tab10")
    for c, (names, col_title) in enumerate(zip(columns, titles, strict=True)):
        for k, g in enumerate(names):
            colour = palette(k)
            runs = [s.name for s in specs if s.group == g]
            curves = [run_curves(rows, n) for n in runs]
            n_pts = min(len(cv[0]) for cv in curves)
            for cv in curves:
                axes[0, c].plot(cv[0], cv[1], color=colour, lw=0.5, alpha=0.35)
                axes[1, c].plot(cv[2], cv[3], color=colour, lw=0.5, alpha=0.35)
                hit = np.asarray(cv[4], dtype=bool)
                axes[1, c].plot(
                    np.asarray(cv[2])[hit],
                    np.asarray(cv[3], dtype=float)[hit],
                    "o",
                    color=colour,
                    ms=2,
                )
            y = np.array([cv[1][:n_pts] for cv in curves], dtype=float)
            axes[0, c].plot(curves[0][0][:n_pts], np.median(y, axis=0), color=colour, lw=2, label=g)
            n_ev = min(len(cv[2]) for cv in curves)
            yp = np.array([cv[3][:n_ev] for cv in curves], dtype=float)
            axes[1, c].plot(curves[0][2][:n_ev], np.median(yp, axis=0), color=colour, lw=2)
        axes[0, c].set_title(col_title, fontsize=10)
        axes[0, c].legend(fontsize=7, loc="lower right")
        axes[1, c].set_xlabel("trials")
        for ax in axes[:, c]:
            ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("mean return of the iteration's trials")
    axes[1, 0].set_ylabel("return of the mean policy (dots: success)")
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)
    return png
