"""``rpgpe video RUN_DIR``: film what the robot learned (cf. the paper's Fig. 7, 8 and 10).

Two sources:

- **the mean policy** (default): the mean of the run's ``rho.npz``, run once in-process
  without exploration, exactly as ``rpgpe evaluate`` runs it. The cart-pole film shows the
  simulated CB-i (rendered by MuJoCo from a camera in front of it) beside the virtual
  cart-pole its PS Move drives; the basketball film shows the robot, the ball's flight and
  the goal ring from the side, the crossing of the goal plane as the stereo tracker measured
  it on the rendered images written into the last frames.
- **a recorded episode** (``--episode BAG``, or ``--iteration K [--trial J]`` of the run's
  own bags): the cart-pole film is drawn from the bag's ``/joint_states`` and
  ``/cartpole/joint_states`` (so it works for bags recorded over ROS or from hardware
  topics); the basketball film shows the bag's own stereo pair (``/stereo/*/image_raw``:
  what the tracker saw) and the crossing it reported.

The output is MP4 (H.264, by the ffmpeg of ``imageio-ffmpeg``) or GIF (Pillow), chosen by
the suffix of ``--out``. Frames are taken at ``fps`` frames per video second and ``speed``
seconds of robot time per video second, from the nearest recorded instant (2 ms steps;
camera frames for a basketball bag).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rpgpe_learner.learning import tasks
from rpgpe_learner.runtime import backends, loop

FloatArray = NDArray[np.float64]
Image = NDArray[np.uint8]

#: frame size of the robot view (pixels); the cart-pole panel is as large again
VIEW_W, VIEW_H = 400, 300
#: suffixes ``--out`` may have
FORMATS = (".mp4", ".gif")
#: robot seconds per video second by task (the throw is short: slow motion)
DEFAULT_SPEED = {"cartpole": 1.0, "basketball": 0.5}
#: how long the last frame is held (video seconds)
HOLD_S = 0.6


class VideoError(ValueError):
    """The video cannot be made from what was given (what was expected and what came)."""


@dataclass
class Film:
    """What a video shows, sampled at the recorded instants.

    Either ``qpos`` (the model's joint positions, one row per instant; rendered from a
    camera) or ``pairs`` (recorded stereo images) is set.
    """

    task: str
    times: FloatArray
    title: str
    qpos: FloatArray | None = None
    cartpole: FloatArray | None = None  # (T, 2): cart position eta (m), pole angle psi (rad)
    pole_length: float = 0.0  # m, of the drawn cart-pole
    #: (T, 2): what drives the cart: the PS Move's pitch rate (rad/s) and the cart force it
    #: becomes (N), the force that moved the cart into this instant (0 at the start)
    drive: FloatArray | None = None
    force_limit: float = 0.0  # N, the force's saturation (the drawn arrow's full length)
    pairs: list[tuple[Image, Image]] | None = None
    ending: str = ""  # written on the frames from ``ending_from`` (s) on
    ending_from: float = math.inf


# ------------------------------------------------------------------------ sources


def _load_run(run: Path) -> dict[str, Any]:
    try:
        summary: dict[str, Any] = json.loads((run / "summary.json").read_text())
    except FileNotFoundError:
        raise VideoError(f"{run / 'summary.json'}: expected the summary of a run") from None
    except json.JSONDecodeError as exc:
        raise VideoError(f"{run / 'summary.json'}: expected JSON, got {exc}") from exc
    if summary.get("task") not in tasks.TASKS:
        raise VideoError(f"{run}: expected a task in {tasks.TASKS}, got {summary.get('task')!r}")
    return summary


def film_mean_policy(run_dir: str | Path) -> Film:
    """One trial of the run's mean policy (no exploration), recorded at every 2 ms step."""
    run = Path(run_dir)
    summary = _load_run(run)
    try:
        mean, _ = loop.load_rho(run)
    except FileNotFoundError as exc:
        raise VideoError(str(exc)) from None
    name = summary["task"]
    task = tasks.make_task(name, tasks.recorded_overrides(summary))
    if mean.shape != (task.policy().dim,):
        raise VideoError(
            f"{run / 'rho.npz'}: expected a mean of {task.policy().dim} parameters for the "
            f"{name} policy, got shape {mean.shape}"
        )
    rows = summary.get("iterations") or []
    after = int(rows[-1]["trials_so_far"]) if rows else 0
    if name == "cartpole":
        cp_backend = backends.CartPoleInProcess(task, log=True)  # type: ignore[arg-type]
        batch = cp_backend.run(0, mean[None])
        log = cp_backend.last_log
        qpos = np.concatenate([log["initial_q"][None, 0], log["q"][:, 0]])
        state = np.concatenate([log["initial_cartpole"][None, 0], log["cartpole"][:, 0]])
        held = "holds the pole up" if bool(batch.success[0]) else "does not hold the pole up"
        cp = cp_backend.cartpole
        drive = np.zeros((qpos.shape[0], 2))
        drive[1:, 0] = log["gyro"][:, 0, cp.gyro_axis]
        drive[1:, 1] = log["force"][:, 0]
        return Film(
            task=name,
            times=np.arange(qpos.shape[0], dtype=np.float64) * task.dt,
            title=f"mean policy after {after} trials",
            qpos=qpos,
            cartpole=state[:, [0, 2]],
            pole_length=cp.pole_length,
            drive=drive,
            force_limit=cp.force_limit,
            ending=f"return {batch.returns[0]:.1f}: it {held}",
            ending_from=task.duration,
        )
    bb_backend = backends.BasketballInProcess(task)  # type: ignore[arg-type]
    sim0 = bb_backend._sim(1)
    sim0.reset()
    frames = [np.array(sim0.data(0).qpos)]

    def observe(k: int, sim: Any) -> None:
        frames.append(np.array(sim.data(0).qpos))

    bb_backend.observer = observe
    batch = bb_backend.run(0, mean[None])
    qpos = np.array(frames)
    dist = float(batch.extras["distance"][0])
    if math.isfinite(dist):
        verdict = "scored" if bool(batch.success[0]) else "missed"
        ending = f"tracked crossing {100 * dist:.1f} cm from the goal centre: {verdict}"
    else:
        ending = "the tracker saw no crossing of the goal plane"
    return Film(
        task=name,
        times=np.arange(qpos.shape[0], dtype=np.float64) * task.dt,
        title=f"mean policy after {after} trials",
        qpos=qpos,
        ending=ending,
        ending_from=float(batch.extras["trial_time"][0]) - 1e-9,
    )


def episode_bag(run_dir: str | Path, iteration: int, trial: int) -> Path:
    """The run's recorded bag of ``trial`` in ``iteration``."""
    from rpgpe_learner.experience import store

    path = store.episode_path(run_dir, iteration, trial)
    if not path.is_dir():
        have = store.list_episodes(run_dir)
        hint = f"; it has {len(have)} episodes" if have else "; it has none (run with recording)"
        raise VideoError(f"{path}: expected a recorded episode of the run{hint}")
    return path


def film_episode(bag: str | Path) -> Film:
    """A recorded episode: the cart-pole from its joint states, the basketball from its
    stereo images."""
    from rpgpe_learner.experience import reader, store

    path = Path(bag)
    try:
        ep = reader.read_episode(path)
    except (FileNotFoundError, store.IncompleteEpisodeError) as exc:
        raise VideoError(str(exc)) from None
    title = path.name
    try:
        r = ep.trial_record
        title = f"{path.name}: return {r.ret:.1f}"
    except (store.IncompleteEpisodeError, ValueError):
        pass  # a bag without a record (e.g. from hardware topics) is still filmed
    if ep.count("/cartpole/joint_states"):
        return _cartpole_from_bag(ep, title)
    if ep.count("/stereo/left/image_raw"):
        return _basketball_from_bag(ep, title)
    raise VideoError(
        f"{path}: expected /cartpole/joint_states (cart-pole) or /stereo/left/image_raw "
        f"(basketball) messages, got topics {sorted(t for t in ep.topics if ep.count(t))}"
    )


def _cartpole_from_bag(ep: Any, title: str) -> Film:
    from robot_sim_bridge import sim

    model = sim.load_model(sim.model_path("cartpole"))
    adr = {model.joint(i).name: int(model.jnt_qposadr[i]) for i in range(model.njnt)}
    states = ep.messages["/cartpole/joint_states"]
    joints = ep.messages.get("/joint_states", [])
    if not joints:
        raise VideoError(f"{ep.path}: expected /joint_states messages to draw the robot, got none")
    t0 = states[0][0]
    times = np.array([t - t0 for t, _ in states]) * 1e-9
    pole = np.full((len(states), 2), np.nan)
    drive = np.zeros((len(states), 2))
    for k, (_, msg) in enumerate(states):
        pos = dict(zip(msg.name, msg.position, strict=False))
        pole[k] = pos.get("cart", np.nan), pos.get("pole", np.nan)
        effort = dict(zip(msg.name, msg.effort, strict=False))
        drive[k, 1] = effort.get("cart", 0.0)  # F_k, the force of the step into this state
    if not np.isfinite(pole).all():
        raise VideoError(
            f"{ep.path}: /cartpole/joint_states: expected finite 'cart' and 'pole' positions"
        )
    # the robot's state at each cart-pole instant: the latest /joint_states at or before it
    jt = np.array([t for t, _ in joints], dtype=np.int64)
    home = sim.HOME_POSTURE
    qpos = np.tile(np.asarray(home, dtype=float), (len(states), 1))
    known = [False] * len(states)
    for k, (t, _) in enumerate(states):
        j = int(np.searchsorted(jt, t, side="right")) - 1
        if j < 0:
            continue
        msg = joints[j][1]
        for nm, q in zip(msg.name, msg.position, strict=False):
            if nm in adr and math.isfinite(q):
                qpos[k, adr[nm]] = q
        known[k] = True
    if not all(known):
        raise VideoError(
            f"{ep.path}: expected a /joint_states message at or before every cart-pole state, "
            f"got the first at {(jt[0] - t0) * 1e-9:.3f} s"
        )
    from psmove_bridge.cartpole import CartPoleParams

    cp = CartPoleParams.from_dict(backends.default_cartpole_params())
    imu = ep.messages.get("/psmove/imu", [])
    if imu:  # the pitch rate of the Imu the cart-pole step integrated (the same stamp)
        rates = {t: msg.angular_velocity for t, msg in imu}
        for k, (t, _) in enumerate(states):
            w = rates.get(t)
            if w is not None and k:
                drive[k, 0] = (w.x, w.y, w.z)[cp.gyro_axis]
    return Film(
        task="cartpole",
        times=times,
        title=title,
        qpos=qpos,
        cartpole=pole,
        pole_length=cp.pole_length,
        drive=drive,
        force_limit=cp.force_limit,
    )


def _image(msg: Any, where: str) -> Image:
    enc = str(msg.encoding)
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if enc not in ("rgb8", "bgr8") or step < 3 * w or data.size != h * step:
        raise VideoError(
            f"{where}: expected an rgb8 or bgr8 image of height x step bytes, got {enc!r} "
            f"{w}x{h}, step {step}, {data.size} bytes"
        )
    img = data.reshape(h, step)[:, : 3 * w].reshape(h, w, 3)
    return np.ascontiguousarray(img[:, :, ::-1] if enc == "bgr8" else img)


def _basketball_from_bag(ep: Any, title: str) -> Film:
    lefts = ep.messages["/stereo/left/image_raw"]
    rights = {t: m for t, m in ep.messages.get("/stereo/right/image_raw", [])}
    t0 = lefts[0][0]
    pairs, times = [], []
    for t, msg in lefts:
        left = _image(msg, f"{ep.path}: /stereo/left/image_raw")
        right = (
            _image(rights[t], f"{ep.path}: /stereo/right/image_raw")
            if t in rights
            else np.zeros_like(left)
        )
        pairs.append((left, right))
        times.append((t - t0) * 1e-9)
    ending, ending_from = "", math.inf
    crossing = ep.messages.get("/ball/crossing", [])
    if crossing:
        t, msg = crossing[-1]
        p = msg.point
        ending = f"tracked crossing of the goal plane at x {p.x:+.3f} m, y {p.y:.3f} m"
        ending_from = (t - t0) * 1e-9
    return Film(
        task="basketball",
        times=np.array(times),
        title=title,
        pairs=pairs,
        ending=ending,
        ending_from=ending_from,
    )


# ------------------------------------------------------------------------ drawing


def _camera(task: str) -> Any:
    from robot_sim_bridge import sim

    cam = sim.mujoco.MjvCamera()
    if task == "cartpole":  # in front of the robot, a little to its left
        cam.lookat[:] = (0.1, 0.15, 1.15)
        cam.distance, cam.azimuth, cam.elevation = 1.7, 200.0, -10.0
    else:  # from the robot's right side: the throw, the flight and the goal 2 m ahead
        cam.lookat[:] = (0.0, 1.05, 1.05)
        cam.distance, cam.azimuth, cam.elevation = 3.3, 180.0, -8.0
    return cam


def _robot_images(film: Film, picks: Sequence[int]) -> list[Image]:
    from robot_sim_bridge import sim  # first: it chooses EGL on a headless machine

    mujoco = sim.mujoco

    model = sim.load_model(sim.model_path(film.task))
    assert film.qpos is not None
    if film.qpos.shape[1] != model.nq:
        raise VideoError(
            f"qpos: expected {model.nq} joint positions for the {film.task} model, "
            f"got {film.qpos.shape[1]}"
        )
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, VIEW_W)
    model.vis.global_.offheight = max(model.vis.global_.offheight, VIEW_H)
    data = mujoco.MjData(model)
    cam = _camera(film.task)
    out: list[Image] = []
    cache: dict[int, Image] = {}
    try:
        renderer = mujoco.Renderer(model, VIEW_H, VIEW_W)
    except Exception as exc:  # no GL backend: say what to do in one line
        raise sim.RenderingUnavailable(
            f"cannot render ({exc}); set MUJOCO_GL=egl (libEGL) or osmesa (libOSMesa), or "
            "run under a display"
        ) from None
    with renderer:
        for k in picks:
            if k not in cache:
                data.qpos[:] = film.qpos[k]
                mujoco.mj_forward(model, data)
                renderer.update_scene(data, camera=cam)
                cache[k] = renderer.render().copy()
            out.append(cache[k])
    return out


#: half the width of the drawn track (m): the cart moves in this fixed frame (it pans only
#: when the cart leaves it)
TRACK_VIEW = 3.0


def _cartpole_panel(
    eta: float,
    psi: float,
    length: float,
    drive: tuple[float, float] | None = None,
    force_limit: float = 0.0,
) -> Image:
    """The virtual cart-pole, drawn as the paper's Fig. 7 in a fixed frame (track, cart,
    pole; upright: 0), and what drives it: the PS Move's pitch rate and the cart force it
    becomes, an arrow on the cart (``drive`` = (rate rad/s, force N))."""
    from PIL import Image as PILImage
    from PIL import ImageDraw

    w, h = VIEW_W, VIEW_H
    img = PILImage.new("RGB", (w, h), (245, 245, 245))
    d = ImageDraw.Draw(img)
    scale = w / (2 * TRACK_VIEW + 0.4)  # pixels per metre: the track window fits the width
    origin = 0.0 if abs(eta) <= TRACK_VIEW else eta - math.copysign(TRACK_VIEW, eta)
    cx, cy = w / 2 + (eta - origin) * scale, h / 2 + 0.05 * h
    d.line([(0, cy), (w, cy)], fill=(150, 150, 150), width=2)
    for x in range(math.floor(origin - TRACK_VIEW - 1), math.ceil(origin + TRACK_VIEW) + 2):
        px = w / 2 + (x - origin) * scale  # a tick per metre of track, 0 m marked
        d.line([(px, cy - 6), (px, cy + 6)], fill=(150, 150, 150), width=2 if x == 0 else 1)
        if x == 0:
            d.text((px - 8, cy + 8), "0 m", fill=(120, 120, 120))
    d.rectangle(
        [cx - 0.2 * scale, cy - 0.08 * scale, cx + 0.2 * scale, cy + 0.08 * scale],
        fill=(70, 70, 70),
    )
    if drive is not None and force_limit > 0:
        rate, force = drive
        tip_x = cx + (force / force_limit) * 0.8 * scale  # full force: 0.8 m of arrow
        if abs(tip_x - cx) >= 2:
            d.line([(cx, cy), (tip_x, cy)], fill=(30, 90, 220), width=5)
            side = 1 if tip_x > cx else -1
            d.polygon([(tip_x + 7 * side, cy), (tip_x, cy - 6), (tip_x, cy + 6)],
                      fill=(30, 90, 220))  # fmt: skip
        d.text((8, 8), "PS Move pitch rate -> cart force", fill=(30, 90, 220))
        d.text((8, 22), f"{rate:+6.2f} rad/s -> {force:+6.1f} N", fill=(30, 90, 220))
    tip = (cx + length * scale * math.sin(psi), cy - length * scale * math.cos(psi))
    d.line([(cx, cy), tip], fill=(200, 30, 30), width=6)
    d.ellipse([cx - 5, cy - 5, cx + 5, cy + 5], fill=(30, 30, 30))
    d.text((8, h - 34), f"cart {eta:+.2f} m", fill=(40, 40, 40))
    d.text((8, h - 20), f"pole {math.degrees(psi):+6.1f} deg from upright", fill=(40, 40, 40))
    return np.asarray(img)


def _caption(img: Image, lines: Sequence[str]) -> Image:
    from PIL import Image as PILImage
    from PIL import ImageDraw

    pil = PILImage.fromarray(img)
    d = ImageDraw.Draw(pil)
    y = 4
    for line in lines:
        if line:
            box = d.textbbox((6, y), line)
            d.rectangle([box[0] - 3, box[1] - 2, box[2] + 3, box[3] + 2], fill=(255, 255, 255))
            d.text((6, y), line, fill=(0, 0, 0))
            y = int(box[3]) + 5
    return np.asarray(pil)


def frame_picks(times: FloatArray, fps: float, speed: float) -> list[int]:
    """Index of the recorded instant nearest to each video frame's robot time, up to the
    last recorded instant, then the last one held for :data:`HOLD_S`."""
    if times.ndim != 1 or times.size == 0 or not np.all(np.diff(times) >= 0):
        raise VideoError(f"times: expected non-decreasing instants, got shape {times.shape}")
    span = float(times[-1] - times[0])
    n = math.floor(span * fps / speed + 1e-9) + 1
    want = times[0] + np.arange(n) * speed / fps
    idx = np.clip(np.searchsorted(times, want), 1, times.size - 1) if times.size > 1 else None
    if idx is None:
        picks = [0] * n
    else:
        before = times[idx - 1]
        picks = list(np.where(want - before <= times[idx] - want, idx - 1, idx).astype(int))
    return picks + [int(times.size - 1)] * round(HOLD_S * fps)


def draw_frames(film: Film, fps: float, speed: float) -> list[Image]:
    """Every frame of the video, as (H, W, 3) uint8 images (W and H even)."""
    picks = frame_picks(film.times, fps, speed)
    pace = "real time" if speed == 1.0 else f"{speed:g}x speed"
    frames: list[Image] = []
    if film.qpos is not None:
        views = _robot_images(film, picks)
        for k, view in zip(picks, views, strict=True):
            t = float(film.times[k] - film.times[0])
            img = view
            if film.cartpole is not None:
                eta, psi = film.cartpole[k]
                drive = None if film.drive is None else (film.drive[k, 0], film.drive[k, 1])
                panel = _cartpole_panel(eta, psi, film.pole_length, drive, film.force_limit)
                img = np.concatenate([view, panel], axis=1)
            end = film.ending if t >= film.ending_from else ""
            frames.append(_caption(img, [film.title, f"t = {t:.2f} s ({pace})", end]))
    else:
        assert film.pairs is not None
        for k in picks:
            left, right = film.pairs[k]
            t = float(film.times[k] - film.times[0])
            img = np.concatenate([left, right], axis=1)
            end = film.ending if t >= film.ending_from else ""
            frames.append(
                _caption(img, [film.title, f"t = {t:.3f} s ({pace}), left | right camera", end])
            )
    return [_even(f) for f in frames]


def _even(img: Image) -> Image:
    h, w = img.shape[0] // 2 * 2, img.shape[1] // 2 * 2  # H.264 (yuv420p) wants even sizes
    return np.ascontiguousarray(img[:h, :w])


def write_video(frames: Sequence[Image], out: Path, fps: float) -> Path:
    """Write ``frames`` to ``out`` (.mp4 through imageio-ffmpeg, .gif through Pillow)."""
    suffix = out.suffix.lower()
    if suffix not in FORMATS:
        raise VideoError(f"--out: expected a file name ending in {' or '.join(FORMATS)}, got {out}")
    if not frames:
        raise VideoError("frames: expected at least one frame, got none")
    out.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".gif":
        from PIL import Image as PILImage

        images = [
            PILImage.fromarray(f).quantize(colors=128, dither=PILImage.Dither.NONE) for f in frames
        ]
        images[0].save(
            out, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0
        )
        return out
    try:
        import imageio_ffmpeg  # the ffmpeg binary and a frame pipe into it
    except ImportError:
        raise VideoError(
            f"{out}: MP4 needs imageio-ffmpeg (pip install imageio-ffmpeg); or write a .gif"
        ) from None
    h, w = frames[0].shape[:2]
    writer = imageio_ffmpeg.write_frames(
        str(out), (w, h), fps=fps, codec="libx264", quality=7, macro_block_size=1,
        ffmpeg_log_level="error",
    )  # fmt: skip
    writer.send(None)  # start ffmpeg
    try:
        for f in frames:
            writer.send(f)
    finally:
        writer.close()
    return out


def video_run(
    run_dir: str | Path,
    *,
    iteration: int | None = None,
    trial: int | None = None,
    episode: str | Path | None = None,
    out: str | Path | None = None,
    fps: float = 25.0,
    speed: float | None = None,
) -> Path:
    """Film the run's mean policy, or one of its recorded episodes; returns the file."""
    run = Path(run_dir)
    if not math.isfinite(fps) or fps <= 0:
        raise VideoError(f"--fps: expected a frame rate > 0, got {fps}")
    if speed is not None and (not math.isfinite(speed) or speed <= 0):
        raise VideoError(f"--speed: expected a factor > 0, got {speed}")
    if episode is not None and (iteration is not None or trial is not None):
        raise VideoError("--episode: expected alone, got it with --iteration/--trial")
    if trial is not None and iteration is None:
        raise VideoError("--trial: expected with --iteration K")
    if out is not None and Path(out).suffix.lower() not in FORMATS:
        raise VideoError(f"--out: expected a file name ending in {' or '.join(FORMATS)}, got {out}")
    if episode is not None:
        film = film_episode(episode)
        default = run / f"{Path(episode).name}.mp4"
    elif iteration is not None:
        bag = episode_bag(run, iteration, 0 if trial is None else trial)
        film = film_episode(bag)
        default = run / f"{bag.name}.mp4"
    else:
        film = film_mean_policy(run)
        default = run / "mean_policy.mp4"
    target = Path(out) if out is not None else default
    pace = DEFAULT_SPEED[film.task] if speed is None else speed
    return write_video(draw_frames(film, fps, pace), target, fps)
