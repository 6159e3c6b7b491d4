"""``rpgpe soak``: a long cart-pole run over ROS, watched for leaks, slow-down and losses.

The run is an ordinary ``rpgpe learn --transport ros`` (three node processes, lockstep,
every episode recorded); beside it a sampler reads, every ``interval`` seconds, each
process's resident memory (``VmRSS``) and open file descriptors from ``/proc`` (the three
nodes and this supervisor). Afterwards every episode bag is read back and checked against
the lockstep protocol: ``steps + 1`` stamps ``k dt`` on ``/clock``, ``/joint_states``,
``/psmove/imu`` and ``/cartpole/joint_states``, ``steps`` on ``/joint_commands``, one
trial record; any other count, a missing or repeated stamp is a lost (or duplicated)
message. ``soak.json`` holds the samples and the verdict, ``soak.png`` shows memory,
descriptors and seconds per trial over the run.
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from pathlib import Path
from typing import Any

#: topics of a cart-pole episode with one message per lockstep step k = 0..steps
_PER_STATE = ("/clock", "/joint_states", "/psmove/imu", "/cartpole/joint_states")


def _proc(pid: int) -> tuple[float, int] | None:
    """(resident MiB, open descriptors) of a live process, None once it is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            rss_kb = next(int(ln.split()[1]) for ln in f if ln.startswith("VmRSS:"))
        fds = len(os.listdir(f"/proc/{pid}/fd"))
    except (OSError, StopIteration, ValueError):
        return None
    return rss_kb / 1024.0, fds


class _Sampler(threading.Thread):
    def __init__(self, interval: float) -> None:
        super().__init__(daemon=True)
        self.interval = interval
        self.pids: dict[str, int] = {"rpgpe": os.getpid()}
        self.samples: list[dict[str, Any]] = []
        self.halt = threading.Event()
        self.t0 = time.monotonic()

    def run(self) -> None:
        while not self.halt.is_set():
            t = round(time.monotonic() - self.t0, 3)
            for name, pid in list(self.pids.items()):
                got = _proc(pid)
                if got is not None:
                    self.samples.append({"t": t, "process": name, "rss_mib": got[0], "fds": got[1]})
            self.halt.wait(self.interval)


def check_episode(path: Path, steps: int, dt_ns: int) -> str | None:
    """None if the bag has every lockstep message exactly once, else what is wrong."""
    from rpgpe_learner.experience import reader, trial_record

    ep = reader.read_episode(path, raw=True)
    want = {t: [k * dt_ns for k in range(steps + 1)] for t in _PER_STATE}
    want["/joint_commands"] = [k * dt_ns for k in range(steps)]
    for topic, stamps in want.items():
        got = sorted(t for t, _ in ep.messages.get(topic, []))
        if got != stamps:
            missing = len(set(stamps) - set(got))
            extra = len(got) - len(set(got)) + len(set(got) - set(stamps))
            return (
                f"{topic}: {len(got)} messages, expected {len(stamps)} ({missing} missing, "
                f"{extra} extra)"
            )
    if ep.count(trial_record.TRIAL_TOPIC) != 1:
        return (
            f"{trial_record.TRIAL_TOPIC}: {ep.count(trial_record.TRIAL_TOPIC)} records, expected 1"
        )
    return None


def _growth(values: list[float]) -> dict[str, float]:
    """Median of the first and of the last tenth of a series, and their difference."""
    import numpy as np

    k = max(1, len(values) // 10)
    first, last = float(np.median(values[:k])), float(np.median(values[-k:]))
    return {"first": round(first, 3), "last": round(last, 3), "change": round(last - first, 3)}


def soak(
    out: str | Path,
    *,
    trials: int = 1000,
    duration: float = 0.5,
    seed: int = 0,
    interval: float = 1.0,
    progress: Any = print,
) -> dict[str, Any]:
    """Run the soak into ``out`` and return (and write) its report."""
    from rpgpe_learner.experience import store
    from rpgpe_learner.learning.tasks import CartPoleTask
    from rpgpe_learner.ros.transport import learn_over_ros

    out = Path(out)
    if trials < 10:
        raise ValueError(f"--trials: expected at least 10 (one iteration), got {trials}")
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"--duration: expected a number of seconds > 0, got {duration}")
    task = CartPoleTask(duration=duration)
    iterations = math.ceil(trials / task.trials)
    sampler = _Sampler(interval)

    def on_started(b: Any) -> None:
        for name, node in b.nodes.items():
            sampler.pids[name] = node.pid
        sampler.start()

    t0 = time.monotonic()
    try:
        summary = learn_over_ros(
            task_name="cartpole",
            method="riwpgpe",
            iterations=iterations,
            seed=seed,
            run_dir=out,
            overrides={"duration": duration},
            progress=progress,
            on_started=on_started,
        )
    finally:
        sampler.halt.set()
    wall = time.monotonic() - t0
    rows = summary["iterations"]
    steps = round(duration / task.dt)
    dt_ns = round(task.dt * 1e9)
    problems = []
    paths = store.list_episodes(out)
    for p in paths:
        why = check_episode(p, steps, dt_ns)
        if why is not None:
            problems.append(f"{p.name}: {why}")
    per_trial = []
    last = 0.0
    for r in rows:
        per_trial.append((float(r["elapsed_s"]) - last) / max(1, int(r["valid"])))
        last = float(r["elapsed_s"])
    processes = sorted({s["process"] for s in sampler.samples})
    report = {
        "trials": sum(int(r["valid"]) for r in rows),
        "iterations": len(rows),
        "trial_duration_s": duration,
        "wall_s": round(wall, 1),
        "episodes_checked": len(paths),
        "episodes_with_lost_messages": problems,
        "invalid_trials": sum(len(r["returns"]) - int(r["valid"]) for r in rows),
        "seconds_per_trial": _growth(per_trial),
        "rss_mib": {
            n: _growth([s["rss_mib"] for s in sampler.samples if s["process"] == n])
            for n in processes
        },
        "open_fds": {
            n: _growth([float(s["fds"]) for s in sampler.samples if s["process"] == n])
            for n in processes
        },
        "seconds_per_trial_per_iteration": [round(x, 4) for x in per_trial],
        "samples": sampler.samples,
    }
    (out / "soak.json").write_text(json.dumps(report, indent=1))
    plot(report, out / "soak.png")
    return report


def plot(report: dict[str, Any], png: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(8, 8.5))
    samples = report["samples"]
    for name in sorted({s["process"] for s in samples}):
        mine = [s for s in samples if s["process"] == name]
        t = [s["t"] / 60 for s in mine]
        axes[0].plot(t, [s["rss_mib"] for s in mine], label=name)
        axes[1].plot(t, [s["fds"] for s in mine], label=name)
    axes[0].set_ylabel("resident memory (MiB)")
    axes[1].set_ylabel("open file descriptors")
    for ax in axes[:2]:
        ax.set_xlabel("minutes")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    per = report["seconds_per_trial_per_iteration"]
    n = report["trials"] / max(1, report["iterations"])
    axes[2].plot([(i + 1) * n for i in range(len(per))], per, ".-")
    axes[2].set_xlabel("trials")
    axes[2].set_ylabel("wall seconds per trial")
    axes[2].grid(alpha=0.3)
    lost = len(report["episodes_with_lost_messages"])
    fig.suptitle(
        f"Soak over ROS: {report['trials']} trials of {report['trial_duration_s']:g} s, "
        f"{report['episodes_checked']} bags checked, {lost} with lost messages"
    )
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)
    return png
