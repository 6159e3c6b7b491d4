"""How to store the basketball's camera images in the episode bags: measured.

    .venv/bin/python tools/image_compression.py [RUN_DIR]

One shot of the run's mean policy (default: results/basketball/runs/riwpgpe_seed0, a
learned shot) is run in-process and written as an episode bag the way ``rpgpe learn``
writes it (raw ``sensor_msgs/Image`` rgb8 in zstd-compressed MCAP chunks). Printed: the
bag's size, the images' raw bytes, and what lossless PNG (``sensor_msgs/CompressedImage``,
OpenCV at its default level and at level 1) would weigh and cost to encode, checked
lossless by decoding.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def main(argv: list[str]) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    import cv2
    from rpgpe_learner.experience import episodes
    from rpgpe_learner.learning import tasks
    from rpgpe_learner.runtime import backends, loop

    run = Path(argv[0] if argv else "results/basketball/runs/riwpgpe_seed0")
    summary = json.loads((run / "summary.json").read_text())
    if summary["task"] != "basketball":
        print(f"{run}: expected a basketball run, got {summary['task']}", file=sys.stderr)
        return 2
    task = tasks.make_task("basketball", summary.get("overrides") or {})
    mean, std = loop.load_rho(run)
    backend = backends.BasketballInProcess(task, log=True)  # type: ignore[arg-type]
    batch = backend.run(0, mean[None])
    images = [im for _, left, right, _ in backend.last_log["frames"][0] for im in (left, right)]
    with tempfile.TemporaryDirectory() as tmp:
        (path,) = episodes.record_batch(
            Path(tmp), 0, "basketball", backend, mean[None], mean, std, batch
        )
        bag_bytes = sum(f.stat().st_size for f in path.iterdir())
    raw = sum(im.nbytes for im in images)
    print(f"{run}: one shot of the mean policy, {len(images) // 2} stereo pairs")
    print(f"  episode bag as written (raw rgb8, zstd chunks): {bag_bytes / 1e6:.3f} MB")
    print(f"  the images uncompressed:                        {raw / 1e6:.3f} MB")
    for label, params in (("default level", []), ("level 1", [cv2.IMWRITE_PNG_COMPRESSION, 1])):
        t0 = time.perf_counter()
        pngs = [cv2.imencode(".png", im[:, :, ::-1], params)[1] for im in images]
        wall = time.perf_counter() - t0
        same = all(
            np.array_equal(cv2.imdecode(p, cv2.IMREAD_COLOR)[:, :, ::-1], im)
            for p, im in zip(pngs, images, strict=True)
        )
        size = sum(p.nbytes for p in pngs)
        print(
            f"  PNG ({label}): {size / 1e6:.3f} MB of images, {1e3 * wall:.0f} ms to encode "
            f"the shot ({1e3 * wall / len(images):.2f} ms per image), lossless {same}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
