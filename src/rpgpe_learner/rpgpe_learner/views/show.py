"""``rpgpe show RUN_DIR``: what the robot learned, as one picture (cf. the paper's Fig. 7, 8).

The run's current mean policy (``rho.npz``) runs one cart-pole trial in-process; the figure
shows the simulated CB-i at six instants (rendered by MuJoCo from the logged joint angles),
the virtual cart-pole at the same instants, and the pole angle and cart force over the
trial with the success band (|psi| < 0.3 rad over the last 0.5 s).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from rpgpe_learner.learning import tasks
from rpgpe_learner.runtime import backends, loop

#: instants of the filmstrip (s)
FRAMES = (0.0, 0.4, 0.8, 1.2, 1.6, 2.0)


def show_run(run_dir: str | Path, out: str | Path | None = None) -> Path:
    """Render the swing-up of the run's mean policy; returns the PNG path."""
    run = Path(run_dir)
    try:
        summary = json.loads((run / "summary.json").read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{run / 'summary.json'}: expected the summary of a run") from None
    if summary.get("task") != "cartpole":
        raise ValueError(
            f"{run}: expected a cart-pole run (rpgpe show draws the swing-up), got task "
            f"{summary.get('task')!r}; for the basketball use rpgpe evaluate (its joint plot)"
        )
    mean, _ = loop.load_rho(run)
    task = tasks.make_task("cartpole", tasks.recorded_overrides(summary))
    backend = backends.CartPoleInProcess(task, log=True)
    batch = backend.run(0, mean[None])
    log = backend.last_log
    return _plot(run, task, backend, log, batch, Path(out) if out else run / "swing_up.png")


def _robot_frames(backend: Any, q: np.ndarray, steps: list[int]) -> list[np.ndarray]:
    import mujoco

    sim = backend._sim(1)
    model = sim.model
    data = mujoco.MjData(model)
    w, h = 320, 240
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, w)
    model.vis.global_.offheight = max(model.vis.global_.offheight, h)
    cam = mujoco.MjvCamera()
    cam.lookat[:] = (0.1, 0.15, 1.15)
    cam.distance, cam.azimuth, cam.elevation = 1.7, 200.0, -10.0
    images = []
    with mujoco.Renderer(model, h, w) as renderer:
        for k in steps:
            data.qpos[: q.shape[1]] = q[k]
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=cam)
            images.append(renderer.render().copy())
    return images


def _plot(run: Path, task: Any, backend: Any, log: dict[str, Any], batch: Any, png: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dt = task.dt
    cp = log["cartpole"][:, 0]  # (K, 4): eta, eta_dot, psi, psi_dot after each step
    q = np.concatenate([log["initial_q"][None, 0], log["q"][:, 0]])  # (K + 1, 15)
    state = np.concatenate([log["initial_cartpole"][None, 0], cp])  # (K + 1, 4)
    t = np.arange(state.shape[0]) * dt
    steps = [min(round(f / dt), state.shape[0] - 1) for f in FRAMES]
    images = _robot_frames(backend, q, steps)
    L = backend.cartpole.pole_length
    fig = plt.figure(figsize=(13, 7.5))
    grid = fig.add_gridspec(3, len(FRAMES), height_ratios=[1.1, 1.0, 1.1])
    half = 1.4  # m of track shown around the cart
    for j, (k, img) in enumerate(zip(steps, images, strict=True)):
        ax = fig.add_subplot(grid[0, j])
        ax.imshow(img)
        ax.set_axis_off()
        ax.set_title(f"t = {t[k]:.1f} s", fontsize=9)
        ax = fig.add_subplot(grid[1, j])
        eta, psi = state[k, 0], state[k, 2]
        ax.axhline(0.0, color="0.6", lw=1)
        for x in np.arange(math.floor(eta - half), math.ceil(eta + half) + 1):
            ax.plot([x, x], [-0.05, 0.05], color="0.6", lw=0.8)  # a tick per metre of track
        ax.add_patch(plt.Rectangle((eta - 0.2, -0.08), 0.4, 0.16, color="0.3"))
        ax.plot([eta, eta + L * math.sin(psi)], [0, L * math.cos(psi)], color="tab:red", lw=3)
        ax.set_xlim(eta - half, eta + half)
        ax.set_ylim(-1.15, 1.15)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(f"cart at {eta:+.2f} m, psi {psi:+.2f} rad", fontsize=8)
    ax = fig.add_subplot(grid[2, :])
    psi_w = state[:, 2].copy()  # wrapped to (-pi, pi]: break the line where it wraps
    psi_w[1:][np.abs(np.diff(psi_w)) > math.pi] = np.nan
    ax.plot(t, psi_w, color="tab:red", label="pole angle psi (0 upright, +-pi hanging)")
    ax.set_ylim(-math.pi - 0.2, math.pi + 0.2)
    ax.axhspan(
        -task.success_angle,
        task.success_angle,
        xmin=1 - task.success_window / t[-1],
        color="tab:green",
        alpha=0.2,
        label="success band: |psi| < 0.3 rad, last 0.5 s",
    )
    ax2 = ax.twinx()
    ax2.plot(t[1:], log["force"][:, 0], color="0.5", lw=0.8, label="cart force (N)")
    ax2.set_ylabel("cart force (N)", fontsize=8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("psi (rad)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    ax2.legend(loc="upper right", fontsize=8)
    held = "holds the pole up" if bool(batch.success[0]) else "does not hold the pole up"
    rows = json.loads((run / "summary.json").read_text())["iterations"]
    fig.suptitle(
        f"mean policy after {rows[-1]['trials_so_far'] if rows else 0} trials: return "
        f"{batch.returns[0]:.1f}; it {held} (cf. the paper's Fig. 7 and 8)",
        fontsize=11,
    )
    fig.tight_layout()
    fig.savefig(png, dpi=95)
    plt.close(fig)
    return png
