"""``rpgpe video``: films of the mean policy and of recorded episodes.

Every check compares the film with something computed another way: the run's own summary,
a fresh simulation of a recorded trial's parameters, the renderer's images, an independent
reader of the written file.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from rpgpe_learner.experience import reader, store, trial_record
from rpgpe_learner.experiments import evaluate
from rpgpe_learner.learning import tasks
from rpgpe_learner.runtime import backends, loop
from rpgpe_learner.views import video

from rpgpe_learner import cli

os.environ.setdefault("MUJOCO_GL", "egl")


def _learn(tmp_path: Path, task: str, record: bool = True, **overrides: object) -> Path:
    run = tmp_path / task
    loop.learn(
        task_name=task,
        method="riwpgpe",
        iterations=1,
        seed=11,
        run_dir=run,
        record=record,
        overrides=dict(overrides),
        progress=None,
    )
    return run


def _record(run: Path, iteration: int, trial: int) -> trial_record.TrialRecord:
    return reader.read_episode(store.episode_path(run, iteration, trial)).trial_record


def test_frame_picks_take_the_nearest_instant_at_the_asked_speed() -> None:
    hold = round(video.HOLD_S * 25)
    steps = np.arange(1001) * 0.002  # a 2 s cart-pole trial
    picks = video.frame_picks(steps, 25.0, 1.0)
    assert len(picks) == 51 + hold
    assert np.allclose(steps[picks[:51]], np.arange(51) * 0.04)
    assert picks[51:] == [1000] * hold
    slow = video.frame_picks(steps, 25.0, 0.5)  # slow motion: twice the frames
    assert len(slow) == 101 + hold
    assert np.allclose(steps[slow[:101]], np.arange(101) * 0.02)
    # irregular instants (camera frames): the nearest, not the one before
    assert video.frame_picks(np.array([0.0, 0.1, 0.25, 0.3]), 10.0, 1.0)[:4] == [0, 1, 2, 3]
    assert video.frame_picks(np.array([0.0, 0.05, 0.19, 0.3]), 10.0, 1.0)[:4] == [0, 1, 2, 3]
    with pytest.raises(video.VideoError, match="non-decreasing"):
        video.frame_picks(np.array([0.0, 0.2, 0.1]), 10.0, 1.0)


def _red_centroid(img: np.ndarray) -> tuple[float, float]:
    r, g, b = (img[:, :, c].astype(int) for c in range(3))
    ys, xs = np.nonzero((r > 150) & (g < 80) & (b < 80))
    return float(xs.mean()), float(ys.mean())


@pytest.mark.parametrize(
    ("psi", "side"), [(0.0, "up"), (math.pi, "down"), (math.pi / 2, "right"), (-0.5, "left")]
)
def test_the_pole_is_drawn_where_psi_points(psi: float, side: str) -> None:
    """psi = 0 upright, the tip at eta + l sin(psi) (the convention of docs/cartpole.md)."""
    img = video._cartpole_panel(0.3, psi, 0.8)
    x, y = _red_centroid(img)
    scale = video.VIEW_W / (2 * video.TRACK_VIEW + 0.4)  # the fixed frame: 0.3 m right
    cx, cy = video.VIEW_W / 2 + 0.3 * scale, video.VIEW_H / 2 + 0.05 * video.VIEW_H  # pivot
    d = 0.3 * 0.8 * scale  # well short of the pole's midpoint, 0.4 l from the pivot
    assert {"up": y < cy - d, "down": y > cy + d, "right": x > cx + d, "left": x < cx - d / 2}[
        side
    ], (x, y)


def _centroid(img: np.ndarray, colour: tuple[int, int, int], tol: int = 30) -> float:
    """The mean column of the pixels of ``colour`` in the band of the track (not the text)."""
    cy = int(video.VIEW_H / 2 + 0.05 * video.VIEW_H)
    band = img[cy - 8 : cy + 9]
    near = np.all(np.abs(band.astype(int) - np.array(colour)) <= tol, axis=2)
    _, xs = np.nonzero(near)
    return float(xs.mean())


def test_the_cart_moves_in_a_fixed_frame_and_the_force_that_drives_it_shows() -> None:
    """The cart is drawn where it is on a fixed track (not centred), and the PS Move's
    pitch rate and the cart force it becomes show as an arrow and a line (issue 24, item 6)."""
    scale = video.VIEW_W / (2 * video.TRACK_VIEW + 0.4)
    left = _centroid(video._cartpole_panel(-1.0, 0.0, 1.0), (70, 70, 70), tol=5)
    right = _centroid(video._cartpole_panel(1.0, 0.0, 1.0), (70, 70, 70), tol=5)
    assert right - left == pytest.approx(2.0 * scale, abs=3)
    blue = (30, 90, 220)
    pushed = video._cartpole_panel(0.0, math.pi, 1.0, drive=(2.0, 15.0), force_limit=20.0)
    pulled = video._cartpole_panel(0.0, math.pi, 1.0, drive=(-2.0, -15.0), force_limit=20.0)
    pivot = video.VIEW_W / 2
    assert _centroid(pushed, blue, tol=10) > pivot + 20
    assert _centroid(pulled, blue, tol=10) < pivot - 20
    assert not np.array_equal(pushed[:40], video._cartpole_panel(0.0, math.pi, 1.0)[:40])


def test_cartpole_films_of_the_mean_policy_and_of_a_recorded_trial(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = _learn(tmp_path, "cartpole", trials=2, recursions=1)
    summary = json.loads((run / "summary.json").read_text())
    # the mean policy: the trial the run evaluated last, its return as the summary says
    film = video.film_mean_policy(run)
    assert film.qpos is not None and film.cartpole is not None
    assert film.qpos.shape == (1001, 15) and film.cartpole.shape == (1001, 2)
    assert film.drive is not None and film.drive.shape == (1001, 2) and film.force_limit == 20.0
    assert np.abs(film.drive[1:, 1]).max() > 0  # the arm moved the PS Move: a cart force
    assert f"return {summary['final_mean_policy']['return']:.1f}" in film.ending
    assert cli.main(["video", str(run)]) == 0
    out = capsys.readouterr().out
    assert str(run / "mean_policy.mp4") in out
    import imageio_ffmpeg  # ffmpeg itself reads the written MP4 back

    mp4 = str(run / "mean_policy.mp4")
    n, secs = imageio_ffmpeg.count_frames_and_secs(mp4)
    assert n == 51 + round(video.HOLD_S * 25) and secs == pytest.approx(n / 25, abs=0.05)
    meta = next(imageio_ffmpeg.read_frames(mp4))
    assert tuple(meta["size"]) == (2 * video.VIEW_W, video.VIEW_H) and meta["fps"] == 25

    # a recorded trial: the robot and the cart-pole as a fresh simulation of its parameters
    rec = _record(run, 0, 1)
    task = tasks.make_task("cartpole", summary["overrides"])
    backend = backends.CartPoleInProcess(task, log=True)  # type: ignore[arg-type]
    backend.run(0, rec.w[None])
    log = backend.last_log
    q = np.concatenate([log["initial_q"][None, 0], log["q"][:, 0]])
    state = np.concatenate([log["initial_cartpole"][None, 0], log["cartpole"][:, 0]])
    bag = video.film_episode(store.episode_path(run, 0, 1))
    assert bag.qpos is not None and bag.cartpole is not None
    assert bag.qpos.shape == q.shape
    np.testing.assert_array_equal(bag.qpos, q)
    np.testing.assert_array_equal(bag.cartpole, state[:, [0, 2]])
    np.testing.assert_allclose(bag.times, np.arange(q.shape[0]) * task.dt, atol=1e-9)
    gif = tmp_path / "trial1.gif"
    assert cli.main(["video", str(run), "--iteration", "0", "--trial", "1", "--out", str(gif)]) == 0
    from PIL import Image

    with Image.open(gif) as im:  # Pillow merges the held frames into the last one
        assert im.size == (2 * video.VIEW_W, video.VIEW_H)
        ms = []
        for k in range(im.n_frames):
            im.seek(k)
            ms.append(im.info["duration"])
    assert len(ms) == 51 and sum(ms) == 40 * (51 + round(video.HOLD_S * 25))


def test_basketball_films_of_the_mean_policy_and_of_a_recorded_shot(tmp_path: Path) -> None:
    run = _learn(tmp_path, "basketball", trials=2, recursions=0)
    summary = json.loads((run / "summary.json").read_text())
    task = tasks.make_task("basketball", summary["overrides"])
    # the mean policy, filmed at every 2 ms step of the throw and the flight
    film = video.film_mean_policy(run)
    res = evaluate.evaluate_run(run, trials=1, save=False)  # the same shot, as evaluated
    assert film.qpos is not None
    dist = res["distance_m"]["mean"]
    if dist is not None:
        assert f"{100 * dist:.1f} cm from the goal centre" in film.ending
    else:
        assert "no crossing" in film.ending
    backend = backends.BasketballInProcess(task)  # type: ignore[arg-type]
    mean, _ = loop.load_rho(run)
    batch = backend.run(0, mean[None])
    trial_time = float(batch.extras["trial_time"][0])
    assert film.qpos.shape[0] == round(trial_time / task.dt) + 1  # every step, and the reset
    ball = film.qpos[:, 15:18]  # the ball's free joint
    np.testing.assert_array_equal(ball[-1], backend._sim(1).ball_position()[0])  # the end
    assert ball[-1, 2] < task.plane_height
    assert np.ptp(ball, axis=0).max() > 0.05  # it moved

    # a recorded shot: the stereo pairs the tracker saw, as a fresh render of its parameters
    rec = _record(run, 0, 1)
    logged = backends.BasketballInProcess(task, log=True)  # type: ignore[arg-type]
    logged.run(0, rec.w[None])
    frames = logged.last_log["frames"][0]
    bag = video.film_episode(store.episode_path(run, 0, 1))
    assert bag.pairs is not None and len(bag.pairs) == len(frames)
    for (left, right), (_, want_l, want_r, _) in zip(bag.pairs, frames, strict=True):
        np.testing.assert_array_equal(left, want_l)
        np.testing.assert_array_equal(right, want_r)
    np.testing.assert_allclose(bag.times, [f[0] - frames[0][0] for f in frames], atol=1e-9)
    out = video.video_run(run, episode=store.episode_path(run, 0, 1), out=tmp_path / "s.mp4")
    assert out.stat().st_size > 10_000


def test_bad_arguments_are_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["video", str(tmp_path / "missing")]) == 2
    assert "expected the summary of a run" in capsys.readouterr().err
    run = _learn(tmp_path, "cartpole", record=False, trials=2, recursions=0)
    cases = [
        (["--out", str(tmp_path / "x.avi")], "ending in .mp4 or .gif"),
        (["--trial", "1"], "--trial: expected with --iteration"),
        (["--iteration", "0"], "it has none (run with recording)"),
        (["--episode", str(tmp_path), "--iteration", "0"], "expected alone"),
        (["--episode", str(run)], "cannot open bag"),
        (["--fps", "0"], "--fps: expected a frame rate > 0"),
    ]
    for args, want in cases:
        assert cli.main(["video", str(run), *args]) == 2, args
        err = capsys.readouterr().err
        assert want in err and len(err.strip().splitlines()) == 1, (args, err)
    assert not list(tmp_path.glob("*.avi"))


def test_a_plain_headless_shell_renders_without_mujoco_gl(tmp_path: Path) -> None:
    """No MUJOCO_GL and no display (a plain shell on a headless machine): rendering picks
    EGL by itself (robot_sim_bridge), so rpgpe video works as the README writes it."""
    import subprocess
    import sys

    run = _learn(tmp_path, "cartpole", record=False, trials=2, recursions=0, duration=0.4)
    env = {
        k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY")
    }
    out = tmp_path / "v.gif"
    p = subprocess.run(
        [sys.executable, "-m", "rpgpe_learner.cli", "video", str(run), "--out", str(out)],
        env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr[-800:]
    assert out.stat().st_size > 10_000
