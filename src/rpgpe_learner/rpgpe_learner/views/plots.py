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
    diag = [r.get("diagnostics") or {} for r in rows]
    recursion = any("ess_total_last" in d for d in diag)
    model = any("model_episodes" in d for d in diag)
    panels = 4 if recursion else 3 if model else 2
    fig, axes = plt.subplots(
        panels,
        1,
        figsize=(7, 5.5 + 3.5 * (panels - 2)),
        sharex=True,
        gridspec_kw={"height_ratios": [3, 1, 1.5, 1.5][:panels]},
    )
    ax1, ax2 = axes[0], axes[1]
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
    ax2.set_ylim(-5, 105)
    ax2.grid(alpha=0.3)
    if recursion:
        _plot_recursion(axes[2], axes[3], it, diag)
    elif model:
        _plot_model(axes[2], it, diag)
    axes[-1].set_xlabel("iteration")
    fig.tight_layout()
    png = Path(out) if out is not None else Path(run_dir) / "learning_curve.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


def _plot_model(ax: Any, it: list[int], diag: list[dict[str, Any]]) -> None:
    """``--method model``: the held-out error of the model fitted before each iteration,
    on that iteration's episodes (the PS Move's angular velocity, open loop), against the
    recorded angular velocity's RMS: the model can be trusted where the error is well below."""

    def col(key: str) -> list[float]:
        return [float("nan") if d.get(key) is None else float(d[key]) for d in diag]

    ax.plot(it, col("model_heldout_gyro_rmse"), color="tab:orange", marker=".",
            label="model's error on the iteration's episodes (RMSE)")  # fmt: skip
    ax.plot(it, col("model_heldout_gyro_rms"), color="0.5", ls="--",
            label="their recorded angular velocity (RMS)")  # fmt: skip
    ax.set_ylabel("PS Move\nrad/s")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=7)


def _plot_recursion(ax3: Any, ax4: Any, it: list[int], diag: list[dict[str, Any]]) -> None:
    """Per tell: the ESS of all stored samples at the recursion's first and last
    application of H, the KL of the whole step (right axis), and the share of the weight
    by the stored sets' age at the first application (stacked)."""

    def col(key: str) -> list[float]:
        return [float("nan") if d.get(key) is None else float(d[key]) for d in diag]

    ax3.plot(it, col("ess_total"), color="tab:green", label="ESS, first application")
    ax3.plot(it, col("ess_total_last"), color="tab:green", ls="--", label="ESS, last")
    ax3.set_ylabel("ESS")
    ax3.set_yscale("log")
    ax3.grid(alpha=0.3)
    kl = ax3.twinx()
    kl.plot(it, col("kl"), color="tab:purple", lw=0.8, label="KL of the step (nats)")
    kl.set_ylabel("KL (nats)", color="tab:purple")
    lines = ax3.get_legend_handles_labels()
    more = kl.get_legend_handles_labels()
    ax3.legend(lines[0] + more[0], lines[1] + more[1], loc="upper right", fontsize=7)
    labels = [b for b in (diag[-1].get("share_by_age_first") or {})]
    shares = [[(d.get("share_by_age_first") or {}).get(b, 0.0) for d in diag] for b in labels]
    if labels:
        ax4.stackplot(it, shares, labels=[f"age {b}" for b in labels], alpha=0.8)
        ax4.legend(loc="upper right", fontsize=6, ncol=4)
    ax4.set_ylabel("weight share\nby age")
    ax4.set_ylim(0, 1)
    ax4.grid(alpha=0.3)
