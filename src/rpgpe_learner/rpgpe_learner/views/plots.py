"""Learning-curve plots of run directories (PNG, headless matplotlib)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def load_summary(run_dir: str | Path) -> dict[str, Any]:
    path = Path(run_dir) / "summary.json"
    try:
        doc: dict[str, Any] = json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: expected the summary.json of a run, found none") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: expected JSON, got a parse error: {exc}") from exc
    if not isinstance(doc.get("iterations"), list) or not doc["iterations"]:
        raise ValueError(f"{path}: expected a non-empty 'iterations' list")
    return doc


def plot_run(run_dir: str | Path, out: str | Path | None = None) -> Path:
    """Plot mean return and success rate per iteration; returns the PNG path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    doc = load_summary(run_dir)
    rows = doc["iterations"]
    it = [r["iteration"] + 1 for r in rows]
    mean = [r["mean_return"] for r in rows]
    best = [r["max_return"] for r in rows]
    succ = [100.0 * r["success_rate"] for r in rows]
    fig, (ax1, ax2) = plt.subplots(
        2, 1, figsize=(7, 5.5), sharex=True, gridspec_kw={"height_ratios": [3, 1]}
    )
    ax1.plot(it, mean, color="tab:red", label="mean return of the N trials")
    ax1.plot(it, best, color="tab:red", alpha=0.3, lw=1, label="best trial")
    ev = [r for r in rows if r.get("mean_policy_return") is not None]
    if ev:
        x_ev = [r["iteration"] + 1 for r in ev]
        ax1.plot(x_ev, [r["mean_policy_return"] for r in ev], color="k", lw=1.2,
                 label="mean policy (no exploration), before the iteration's update")  # fmt: skip
        hit = [r for r in ev if r.get("mean_policy_success")]
        if hit:
            ax1.plot([r["iteration"] + 1 for r in hit], [r["mean_policy_return"] for r in hit],
                     "o", color="k", ms=3, label="mean policy succeeds")  # fmt: skip
    ax1.set_ylabel("return R")
    ax1.grid(alpha=0.3)
    ax1.legend(loc="lower right", fontsize=8)
    ax1.set_title(f"{doc['task']} / {doc['method']} / seed {doc['seed']} ({doc['transport']})")
    ax2.plot(it, succ, color="tab:blue")
    ax2.set_ylabel("success %")
    ax2.set_xlabel("iteration")
    ax2.set_ylim(-5, 105)
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    png = Path(out) if out is not None else Path(run_dir) / "learning_curve.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png
