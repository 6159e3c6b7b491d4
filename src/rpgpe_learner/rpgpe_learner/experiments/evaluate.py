"""``rpgpe evaluate RUN_DIR``: run a run's current mean policy without exploration.

The policy is the mean of ``rho`` saved after the run's last update (``RUN_DIR/rho.npz``);
the task, its parameters and the simulator are the run's own (``summary.json``).  The
trials run in-process and are not told to any learner.  The result is printed and saved
as ``RUN_DIR/evaluation.json`` (and, for the basketball, the measured right-arm joint angles
of every shot as ``RUN_DIR/evaluation_joints.npz``, plotted by :func:`plot_joint_spread`).

The simulated robot has no noise, so ``K`` trials of one policy are identical unless
``torque_noise`` adds execution noise (``CBiSimBatch.set_torque_noise``: a Gaussian torque
disturbance per joint and control step, a fraction of each joint's torque limit, seeded
per trial).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from rpgpe_learner import jsonio
from rpgpe_learner.experiments.protocol import (
    ROBUSTNESS_PERTURBATION,
    ROBUSTNESS_SEED,
    ROBUSTNESS_TORQUE_NOISE,
    ROBUSTNESS_TRIALS,
)
from rpgpe_learner.learning import tasks
from rpgpe_learner.runtime import loop, workers


class EvaluationError(ValueError):
    """The run directory cannot be evaluated (what was expected and what was found)."""


def evaluate_run(
    run_dir: str | Path,
    *,
    trials: int | None = None,
    torque_noise: float = 0.0,
    seed: int = 0,
    save: bool = True,
    perturb: bool = False,
) -> dict[str, Any]:
    """Run the mean policy of the run in ``run_dir`` ``trials`` times (default: 50 shots for
    the basketball, 1 trial for the cart-pole); returns (and saves) the result.

    ``perturb``: each trial starts from a perturbed initial state, the one registered for
    final robustness (``protocol.ROBUSTNESS_PERTURBATION``: the cart-pole's pole and arm;
    the basketball has none), drawn with ``seed`` like the torque noise."""
    run = Path(run_dir)
    try:
        summary = json.loads((run / "summary.json").read_text())
    except FileNotFoundError:
        raise EvaluationError(f"{run / 'summary.json'}: expected the summary of a run") from None
    except json.JSONDecodeError as exc:
        raise EvaluationError(f"{run / 'summary.json'}: expected JSON, got {exc}") from exc
    try:
        mean, _ = loop.load_rho(run)
    except FileNotFoundError as exc:
        raise EvaluationError(str(exc)) from None
    task_name = summary.get("task")
    if task_name not in tasks.TASKS:
        raise EvaluationError(f"{run}: expected a task in {tasks.TASKS}, got {task_name!r}")
    task = tasks.make_task(task_name, tasks.recorded_overrides(summary))
    if mean.shape != (task.policy().dim,):
        raise EvaluationError(
            f"{run / 'rho.npz'}: expected a mean of {task.policy().dim} parameters for "
            f"the {task_name} policy, got shape {mean.shape}"
        )
    if trials is None:
        trials = 50 if task_name == "basketball" else 1
    if trials < 1:
        raise EvaluationError(f"trials: expected an integer >= 1, got {trials}")
    backend = workers.make_backend(task, log=task_name == "basketball")
    backend.torque_noise = float(torque_noise)
    backend.noise_seed = int(seed)
    perturbation = ROBUSTNESS_PERTURBATION[task_name] if perturb else {}
    if perturbation:
        backend.perturbation = tasks.Perturbation(**perturbation)
        backend.perturb_seed = int(seed)
    t0 = time.perf_counter()
    batch = backend.run(0, np.repeat(mean[None], trials, axis=0))
    wall = time.perf_counter() - t0
    rows = summary.get("iterations") or []
    result: dict[str, Any] = {
        "run": str(run),
        "task": task_name,
        "method": summary.get("method"),
        "policy": "mean of rho after the run's last update",
        "after_iterations": len(rows),
        "after_trials": int(rows[-1]["trials_so_far"]) if rows else 0,
        "trials": trials,
        "torque_noise": float(torque_noise),
        "noise_seed": int(seed),
        "perturbation": dict(perturbation),
        "returns": [float(r) for r in batch.returns],
        "mean_return": float(np.mean(batch.returns)),
        "successes": int(np.sum(batch.success)),
        "success_rate": float(np.mean(batch.success)),
        "wall_s": round(wall, 3),
        "robot_time_s": float(batch.robot_time),
    }
    if task_name == "basketball":
        dist = np.asarray(batch.extras["distance"], dtype=float)
        finite = dist[np.isfinite(dist)]
        result["distance_m"] = {
            "mean": float(np.mean(finite)) if finite.size else None,
            "std": float(np.std(finite)) if finite.size else None,
            "max": float(np.max(finite)) if finite.size else None,
            "shots_without_crossing": int(np.sum(~np.isfinite(dist))),
        }
        log = backend.last_log
        result["_joints"] = {
            "times": np.asarray(log["plan"].times),
            "q": np.asarray(log["q"]),
            "q_des": np.asarray(log["plan"].positions),
            "names": list(task.joints),
        }
    if save:
        doc = {k: v for k, v in result.items() if not k.startswith("_")}
        jsonio.write_json(run / "evaluation.json", doc)
        if "_joints" in result:
            j = result["_joints"]
            np.savez(run / "evaluation_joints.npz", times=j["times"], q=j["q"], q_des=j["q_des"])
    return result


def format_result(res: dict[str, Any]) -> str:
    what = "shots" if res["task"] == "basketball" else "trials"
    line = (
        f"rpgpe evaluate: {res['run']}: mean policy after {res['after_trials']} trials: "
        f"{res['successes']} of {res['trials']} {what} successful, mean return "
        f"{res['mean_return']:.3f}"
    )
    if res["task"] == "basketball" and res["distance_m"]["mean"] is not None:
        d = res["distance_m"]
        line += f", {d['mean']:.3f} +- {d['std']:.3f} m from the goal centre"
    if res["torque_noise"] > 0:
        line += f" (torque noise {100 * res['torque_noise']:g} % of the limits)"
    if res.get("perturbation"):
        line += (
            " (perturbed initial states: "
            + ", ".join(f"{k.replace('_', ' ')} +-{v:g}" for k, v in res["perturbation"].items())
            + ")"
        )
    return line


def plot_joint_spread(res: dict[str, Any], png: str | Path) -> Path:
    """Mean and standard deviation over the shots of the measured right-arm joint angles
    (cf. the paper's Fig. 11), with the desired trajectory dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    j = res["_joints"]
    t, q, q_des = j["times"], j["q"], j["q_des"]
    if q.ndim != 3 or q.shape[2] != len(j["names"]) or q.shape[1] != len(t):
        raise ValueError(
            f"joints: expected (shots, {len(t)} steps, {len(j['names'])} joints) of angles, "
            f"got shape {q.shape}"
        )
    fig, axes = plt.subplots(len(j["names"]), 1, figsize=(6, 9), sharex=True)
    for k, ax in enumerate(axes):
        m, sd = q[:, :, k].mean(0), q[:, :, k].std(0)
        ax.plot(t, m, color="tab:red", lw=1.2)
        ax.fill_between(t, m - sd, m + sd, color="tab:red", alpha=0.25, lw=0)
        ax.plot(t, q_des[:, :, k].mean(0), color="k", lw=0.8, ls="--")
        ax.set_ylabel(j["names"][k].removeprefix("r_") + "\n(rad)", fontsize=7)
        ax.tick_params(labelsize=7)
    axes[-1].set_xlabel("time (s)")
    noise = res["torque_noise"]
    fig.suptitle(
        f"measured right-arm joint angles over {res['trials']} test shots of the mean policy:\n"
        f"mean and std (red), desired (dashed); {res['successes']} of {res['trials']} scored"
        + (f"; torque noise {100 * noise:g} % of the limits" if noise else "; no noise: std 0"),
        fontsize=8,
    )
    fig.tight_layout()
    out = Path(png)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def plot_saved_joint_spread(run_dir: str | Path) -> Path:
    """:func:`plot_joint_spread` of the shots an earlier ``rpgpe evaluate`` saved in
    ``run_dir`` (``evaluation.json`` and ``evaluation_joints.npz``), as
    ``run_dir/evaluation_joints.png`` (the paper's Fig. 11).

    Raises:
        FileNotFoundError: the run has no saved basketball evaluation.
    """
    run = Path(run_dir)
    doc_path, npz_path = run / "evaluation.json", run / "evaluation_joints.npz"
    if not (doc_path.is_file() and npz_path.is_file()):
        raise FileNotFoundError(
            f"{run}: expected evaluation.json and evaluation_joints.npz of rpgpe evaluate "
            "(basketball), found none"
        )
    res: dict[str, Any] = json.loads(doc_path.read_text())
    summary = json.loads((run / "summary.json").read_text())
    task = tasks.make_task(summary["task"], tasks.recorded_overrides(summary))
    with np.load(npz_path) as j:
        res["_joints"] = {k: j[k] for k in ("times", "q", "q_des")}
    res["_joints"]["names"] = list(task.joints)
    return plot_joint_spread(res, run / "evaluation_joints.png")


def robustness(run_dir: str | Path) -> dict[str, Any]:
    """Final robustness (``protocol``, registered for issue 25): the final mean policy's
    successes in ``ROBUSTNESS_TRIALS`` trials with ``ROBUSTNESS_TORQUE_NOISE`` and the
    task's perturbed initial state, seeded from ``ROBUSTNESS_SEED``; nothing is saved."""
    res = evaluate_run(
        run_dir,
        trials=ROBUSTNESS_TRIALS,
        torque_noise=ROBUSTNESS_TORQUE_NOISE,
        seed=ROBUSTNESS_SEED,
        save=False,
        perturb=True,
    )
    keep = ("trials", "successes", "success_rate", "mean_return", "torque_noise", "perturbation")
    return {k: res[k] for k in keep}


def how_it_ends(
    run_dir: str | Path, cartpole_params: dict[str, Any] | None = None
) -> dict[str, Any]:
    """How a cart-pole run's final mean policy ends, from the nominal start without noise
    (the evaluation the run's criteria count). Returns: ``success``; ``track_end_s``, the
    first time the cart is at an end of the track (None: never); ``pole_out_s``, the first
    time within the success window that the pole is beyond the success angle (None: never);
    ``at_end_first``: the cart reached the track's end while the pole was still within the
    success angle (for a failed policy: the end came first); ``worst_psi_in_window``: the
    largest ``|psi|`` the success window saw; ``succeeds_without_track_ends``: the same
    policy from the same start on a track without ends (``track_half_length`` infinite).
    ``cartpole_params``: the virtual cart-pole's (default: ``bridge_node``'s, as every run
    uses them). Nothing is saved."""
    from rpgpe_learner.runtime.backends import CartPoleInProcess, default_cartpole_params

    run = Path(run_dir)
    summary = json.loads((run / "summary.json").read_text())
    if summary.get("task") != "cartpole":
        raise EvaluationError(f"{run}: expected a cart-pole run, got {summary.get('task')!r}")
    mean, _ = loop.load_rho(run)
    task = tasks.make_task("cartpole", tasks.recorded_overrides(summary))
    params = dict(default_cartpole_params() if cartpole_params is None else cartpole_params)
    half = float(params["track_half_length"])
    out: dict[str, Any] = {"track_half_length": half}
    for ends in (True, False):
        cp = dict(params, track_half_length=half if ends else float("inf"))
        backend = CartPoleInProcess(task, cartpole_params=cp, log=True)
        batch = backend.run(0, mean[None])
        ok = bool(batch.success[0])
        if not ends:
            out["succeeds_without_track_ends"] = ok
            continue
        state = backend.last_log["cartpole"][:, 0]  # state after each step
        at_end = np.flatnonzero(np.abs(state[:, 0]) >= half)
        window = task.steps - round(task.success_window / task.dt)
        # the pole angles the episode's success sees: the states before steps window..T-1
        seen = state[window - 1 : task.steps - 1, 2]
        out_idx = np.flatnonzero(np.abs(seen) >= task.success_angle)
        t_end = None if at_end.size == 0 else round(float(at_end[0] + 1) * task.dt, 6)
        t_out = None if out_idx.size == 0 else round(float(window + out_idx[0]) * task.dt, 6)
        out.update(
            success=ok,
            mean_policy_return=float(batch.returns[0]),
            track_end_s=t_end,
            pole_out_s=t_out,
            worst_psi_in_window=float(np.max(np.abs(seen))),
            at_end_first=bool(t_end is not None and (t_out is None or t_end <= t_out)),
        )
    return out
