"""Timing of the simulator: ``python -m robot_sim_bridge.bench`` (no rclpy)."""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Callable

import numpy as np


def _median_us(fn: Callable[[], object], calls: int, repeats: int) -> tuple[float, float]:
    """(median, min) over ``repeats`` of the mean time of ``calls`` calls, in microseconds."""
    fn()
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        samples.append((time.perf_counter() - t0) / calls * 1e6)
    return statistics.median(samples), min(samples)


def bench_sim(repeats: int = 7) -> None:
    """Print us per 2 ms control step for N = 1 and 10 robots (cart-pole scene), with and
    without the per-step command and state reads, and the stereo render cost per pair."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from robot_sim_bridge.sim import CARTPOLE_JOINTS, HOME_POSTURE, CBiSimBatch, StereoRig

    for n in (1, 10):
        sim = CBiSimBatch(n, scene="cartpole")
        q = np.tile(HOME_POSTURE[:5], (n, 1))
        qd = np.zeros((n, 5))

        def full(sim: CBiSimBatch = sim, q: np.ndarray = q, qd: np.ndarray = qd) -> None:
            sim.command(q, qd, CARTPOLE_JOINTS)
            sim.step()
            sim.psmove_angular_velocity()
            sim.qpos()

        med, best = _median_us(sim.step, 500, repeats)
        print(f"sim N={n:2d}: step()                 {med:7.1f} us/control step (min {best:.1f})")
        med, best = _median_us(full, 500, repeats)
        print(f"sim N={n:2d}: command+step+gyro+qpos {med:7.1f} us/control step (min {best:.1f})")
        trial = 1000 * med * 1e-6  # one 2 s trial (all N robots in parallel)
        print(
            f"sim N={n:2d}: one 2 s trial of {n} robots       {trial * 1e3:7.1f} ms "
            f"= {2.0 * n / trial:.0f}x real time (robot-seconds per second)"
        )

    sim = CBiSimBatch(1, scene="basketball")
    med, best = _median_us(sim.step, 500, repeats)
    print(f"sim N= 1 basketball: step()                {med:7.1f} us/control step (min {best:.1f})")
    data = sim.data(0)
    for w, h in ((320, 240), (640, 480)):
        rig = sim.stereo_rig(camera_width=w, camera_height=h)

        def pair(rig: StereoRig = rig) -> None:
            rig.render(data)

        med, best = _median_us(pair, 30, repeats)
        print(f"stereo render {w}x{h}: {med / 1e3:6.2f} ms per pair (min {best / 1e3:.2f})")
        rig.close()


if __name__ == "__main__":
    bench_sim()
