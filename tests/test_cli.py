"""The ``rpgpe`` command line: bad task parameters and bad resumes are one line and exit 2."""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path
from typing import Any

import pytest

from rpgpe_learner import cli

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.mark.parametrize(
    ("setting", "message"),
    [
        ("duration=.nan", "duration: expected a number > 0, got nan"),
        ("duration=-1", "duration: expected a number > 0, got -1"),
        ("dt=0", "dt: expected a number > 0, got 0"),
        ("gamma=5", "gamma: expected a number > 0 and <= 1, got 5"),
        ("trials=2.5", "trials: expected an integer >= 1, got 2.5"),
        ("variant=bare", "variant: expected one of ('paper', 'mis'), got 'bare'"),
        ("duration=1.0011", "duration: expected a whole number of control periods"),
        ("recursion=3", "unknown keys ['recursion']"),
        ("joints=[l_elbow, l_elbow]", "joints: expected distinct names from"),
        ("joints=[knee]", "joints: expected distinct names from"),
    ],
)
def test_bad_task_parameters_are_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], setting: str, message: str
) -> None:
    code = cli.main(
        [
            "learn",
            "--no-media",
            "--set",
            setting,
            "--iterations",
            "1",
            "--run-dir",
            str(tmp_path / "r"),
            "--no-record",
            "--quiet",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("rpgpe: error: cartpole task parameters: ") and err.count("\n") == 1
    assert message in err
    assert not (tmp_path / "r" / "summary.json").exists()


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ({"goal_y": float("nan")}, "goal_y: expected a number (finite), got nan"),
        ({"plane_height": float("inf")}, "plane_height: expected a number > 0, got inf"),
        ({"plane_height": 0.0}, "plane_height: expected a number > 0, got 0.0"),
    ],
)
def test_bad_basketball_geometry_is_refused(override: dict[str, float], message: str) -> None:
    from rpgpe_learner.learning import tasks

    with pytest.raises(ValueError, match=re.escape(message)):
        tasks.make_task("basketball", override)


def test_resume_refuses_conflicting_options_and_fewer_iterations(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "r"
    args = ["--set", "trials=2", "--set", "recursions=1", "--no-record", "--quiet"]
    assert cli.main(["learn", "--no-media", "--iterations", "2", "--run-dir", str(run), *args]) == 0
    capsys.readouterr()
    before = (run / "summary.json").read_text()
    for extra, what in (
        (["--set", "trials=3"], "--set"),
        (["--task", "basketball"], "--task"),
        (["--seed", "4"], "--seed"),
    ):
        assert cli.main(["learn", "--no-media", "--resume", str(run), *extra]) == 2
        err = capsys.readouterr().err
        assert err.startswith("rpgpe: error: --resume: expected only") and what in err
    assert cli.main(["learn", "--no-media", "--resume", str(run), "--iterations", "1"]) == 2
    err = capsys.readouterr().err
    assert "expected at least the 2 iterations" in err and "got 1" in err
    assert (run / "summary.json").read_text() == before  # nothing completed was discarded
    assert (
        cli.main(["learn", "--no-media", "--resume", str(run), "--iterations", "3", "--no-record"])
        == 0
    )
    assert len(json.loads((run / "summary.json").read_text())["iterations"]) == 3


def test_a_run_that_fails_in_iteration_0_resumes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The summary exists before the first trial: a rerun into the folder is refused with
    the resume hint, and --resume completes the run."""
    from rpgpe_learner.runtime import loop

    run = tmp_path / "r"

    class Broken:
        def run(self, iteration: int, params: object, explorer: object = None) -> object:
            raise OSError(28, "No space left on device")

    with pytest.raises(OSError, match="No space left"):
        loop.learn(
            task_name="cartpole",
            method="riwpgpe",
            iterations=2,
            seed=0,
            run_dir=run,
            overrides={"trials": 2, "recursions": 1},
            backend=Broken(),
            progress=None,
        )
    doc = json.loads((run / "summary.json").read_text())
    assert doc["iterations"] == [] and doc["requested_iterations"] == 2
    assert cli.main(["learn", "--no-media", "--run-dir", str(run), "--no-record", "--quiet"]) == 2
    assert "use --resume" in capsys.readouterr().err
    assert cli.main(["learn", "--no-media", "--resume", str(run), "--no-record", "--quiet"]) == 0
    assert len(json.loads((run / "summary.json").read_text())["iterations"]) == 2


@pytest.mark.parametrize("damage", ["cut in half", "64 bytes flipped", "no metadata.yaml"])
def test_resume_moves_broken_and_partial_bags_aside_and_reruns_their_trials(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], damage: str
) -> None:
    run = tmp_path / "r"
    args = ["--set", "trials=2", "--set", "recursions=1", "--set", "reuse=2", "--quiet"]
    assert cli.main(["learn", "--no-media", "--iterations", "2", "--run-dir", str(run), *args]) == 0
    before = json.loads((run / "summary.json").read_text())["iterations"]
    episodes = run / "episodes"
    (episodes / ".iter0002_trial00.partial-1-ab" / "iter0002_trial00").mkdir(parents=True)
    bag = episodes / "iter0001_trial01" / "iter0001_trial01.mcap"
    data = bytearray(bag.read_bytes())
    if damage == "cut in half":
        bag.write_bytes(data[: len(data) // 2])
    elif damage == "64 bytes flipped":  # inside the data section: only the CRCs can tell
        mid = len(data) // 2
        data[mid : mid + 64] = bytes(b ^ 0xFF for b in data[mid : mid + 64])
        bag.write_bytes(bytes(data))
    else:
        (bag.parent / "metadata.yaml").unlink()
    capsys.readouterr()
    assert cli.main(["learn", "--no-media", "--resume", str(run), "--iterations", "3"]) == 0
    out = capsys.readouterr().out
    assert "moved iter0001_trial01 to quarantine/iter0001_trial01" in out
    assert "quarantine/.iter0002_trial00.partial-1-ab" in out
    assert sorted(p.name for p in (run / "quarantine").iterdir()) == [
        ".iter0002_trial00.partial-1-ab",
        "iter0001_trial01",
    ]
    after = json.loads((run / "summary.json").read_text())["iterations"]
    assert len(after) == 3
    assert after[0]["returns"] == before[0]["returns"]
    assert after[1]["returns"] == before[1]["returns"]  # the lost trial ran again, the same
    assert (episodes / "iter0001_trial01" / "iter0001_trial01.mcap").exists()


def test_bags_are_written_behind_the_trials_and_all_are_there_at_the_end(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import threading
    import time

    from rpgpe_learner.experience import episodes
    from rpgpe_learner.experience.store import list_episodes
    from rpgpe_learner.runtime import loop

    real = episodes.record_batch
    threads: list[str] = []

    def slow(*args: object, **kwargs: object) -> object:
        threads.append(threading.current_thread().name)
        time.sleep(0.5)  # the next iteration's trials run meanwhile
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(episodes, "record_batch", slow)
    run = tmp_path / "r"
    loop.learn(
        task_name="cartpole",
        method="riwpgpe",
        iterations=3,
        seed=0,
        run_dir=run,
        overrides={"trials": 2, "recursions": 1, "duration": 0.2},
        progress=None,
    )
    assert len(threads) == 3 and all(t.startswith("rpgpe-bags") for t in threads)
    assert len(list_episodes(run)) == 6  # the last iteration's bags were waited for


def test_a_failed_bag_write_stops_the_run_and_resume_completes_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from rpgpe_learner.experience import episodes
    from rpgpe_learner.experience.store import RecordingError
    from rpgpe_learner.runtime import loop

    real = episodes.record_batch
    overrides = {"trials": 2, "recursions": 1, "duration": 0.2}
    ref = loop.learn(
        task_name="cartpole",
        method="riwpgpe",
        iterations=4,
        seed=3,
        run_dir=tmp_path / "ref",
        overrides=overrides,
        progress=None,
        record=False,
    )

    def broken(run: Path, it: int, *args: object, **kwargs: object) -> object:
        if it == 1:
            raise RecordingError(f"{run}: cannot write bag: [Errno 28] No space left on device")
        return real(run, it, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(episodes, "record_batch", broken)
    run = tmp_path / "r"
    with pytest.raises(RecordingError, match="No space left"):
        loop.learn(
            task_name="cartpole",
            method="riwpgpe",
            iterations=4,
            seed=3,
            run_dir=run,
            overrides=overrides,
            progress=None,
        )
    assert len(json.loads((run / "summary.json").read_text())["iterations"]) <= 3
    monkeypatch.setattr(episodes, "record_batch", real)
    assert cli.main(["learn", "--no-media", "--resume", str(run), "--quiet"]) == 0
    got = json.loads((run / "summary.json").read_text())["iterations"]
    assert [r["returns"] for r in got] == [r["returns"] for r in ref["iterations"]]


def test_a_nearly_full_disk_stops_before_writing_and_resume_completes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Free space is checked before each iteration: the run stops with one line and exit 1
    once the next iteration's bags would not fit, nothing torn; --resume finishes it."""
    import shutil as sh
    from collections import namedtuple

    from rpgpe_learner.experience import store
    from rpgpe_learner.runtime import loop

    Usage = namedtuple("Usage", "total used free")
    real = sh.disk_usage
    calls = {"n": 0}

    def filling(path: object) -> object:
        calls["n"] += 1
        u = real(path)  # type: ignore[arg-type]
        free = u.free if calls["n"] <= 2 else store.FREE_SPACE_RESERVE + 1000
        return Usage(u.total, u.total - free, free)

    monkeypatch.setattr(store.shutil, "disk_usage", filling)
    run = tmp_path / "r"
    args = ["--set", "trials=2", "--set", "recursions=1", "--set", "duration=0.2", "--quiet"]
    code = cli.main(["learn", "--no-media", "--iterations", "4", "--run-dir", str(run), *args])
    err = capsys.readouterr().err
    assert code == 1 and err.count("\n") == 1, err
    assert "MiB free, expected at least" in err and "--resume" in err
    doc = json.loads((run / "summary.json").read_text())
    assert len(doc["iterations"]) == 2  # two iterations fitted, the third was not started
    assert len(store.list_episodes(run)) == 4
    assert not [p for p in (run / "episodes").iterdir() if p.name.startswith(".")]
    monkeypatch.setattr(store.shutil, "disk_usage", real)
    assert cli.main(["learn", "--no-media", "--resume", str(run), "--quiet"]) == 0
    ref = loop.learn(
        task_name="cartpole",
        method="riwpgpe",
        iterations=4,
        seed=0,
        run_dir=tmp_path / "ref",
        overrides={"trials": 2, "recursions": 1, "duration": 0.2},
        progress=None,
        record=False,
    )
    got = json.loads((run / "summary.json").read_text())["iterations"]
    assert [r["returns"] for r in got] == [r["returns"] for r in ref["iterations"]]


def test_a_real_file_size_limit_stops_the_run_in_iteration_0_and_resume_completes(
    tmp_path: Path,
) -> None:
    """The kernel refuses the first bag (RLIMIT_FSIZE: EFBIG, the way a full disk refuses
    with ENOSPC): one line, exit 1, nothing torn left; --resume without the limit completes
    the run with the returns of an uninterrupted one."""
    import resource
    import subprocess
    import sys

    from rpgpe_learner.experience import store
    from rpgpe_learner.runtime import loop

    run = tmp_path / "r"
    overrides = {"trials": 3, "duration": 1.0, "recursions": 5}
    sets = [a for k, v in overrides.items() for a in ("--set", f"{k}={v}")]

    def limit() -> None:  # a bag of a 1 s trial is about 0.3 MB
        resource.setrlimit(resource.RLIMIT_FSIZE, (128 * 1024, 128 * 1024))

    p = subprocess.run(
        [sys.executable, "-m", "rpgpe_learner.cli", "learn", "--no-media", "--iterations", "2",
         "--run-dir", str(run), "--quiet", *sets],
        preexec_fn=limit, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert p.returncode == 1, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "bag: [Errno 27] File too large" in lines[0], lines
    assert store.list_episodes(run) == []  # no torn bag left as an episode
    assert cli.main(["learn", "--no-media", "--resume", str(run), "--quiet"]) == 0
    ref = tmp_path / "ref"
    loop.learn(
        task_name="cartpole", method="riwpgpe", iterations=2, seed=0, run_dir=ref,
        overrides=overrides, progress=None, record=False,
    )  # fmt: skip

    def returns(d: Path) -> list[list[float]]:
        return [r["returns"] for r in json.loads((d / "summary.json").read_text())["iterations"]]

    assert returns(run) == returns(ref)
    assert len(store.list_episodes(run)) == 6


def test_a_full_filesystem_at_write_time_stops_the_run_and_resume_completes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """A real ENOSPC from the kernel while the bags are written: a tmpfs too small for the
    run, the free-space check before each iteration disabled (as when another process
    fills the disk in between). One line, exit 1, nothing torn, nothing completed lost;
    once the filesystem is larger, --resume completes the run with the returns of an
    uninterrupted one."""
    import os
    import subprocess

    from rpgpe_learner.experience import reader, store
    from rpgpe_learner.runtime import loop

    mnt = tmp_path / "small"
    mnt.mkdir()
    mount = ["mount", "-t", "tmpfs", "-o", "size=600k", "tmpfs", str(mnt)]
    if os.geteuid() != 0 or subprocess.run(mount, capture_output=True).returncode != 0:
        pytest.skip("needs to mount a small tmpfs (root)")
    try:
        monkeypatch.setattr(store, "check_free_space", lambda *a, **k: 0)
        run = mnt / "r"
        sets = ["--set", "trials=2", "--set", "duration=0.5", "--set", "recursions=1"]
        code = cli.main(
            ["learn", "--no-media", "--iterations", "4", "--run-dir", str(run), "--quiet", *sets]
        )
        err = capsys.readouterr().err
        assert code == 1 and err.count("\n") == 1, err
        assert "No space left on device" in err, err
        scan = reader.scan_run(run)
        assert scan.skipped == []  # every bag left is whole
        assert not [p for p in (run / "episodes").iterdir() if p.name.startswith(".")]
        done = json.loads((run / "summary.json").read_text())["iterations"]
        assert len(done) < 4
        remount = ["mount", "-o", "remount,size=64m", str(mnt)]
        subprocess.run(remount, check=True, capture_output=True)
        assert cli.main(["learn", "--no-media", "--resume", str(run), "--quiet"]) == 0
        got = json.loads((run / "summary.json").read_text())["iterations"]
        assert len(store.list_episodes(run)) == 8
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)
    ref = loop.learn(
        task_name="cartpole",
        method="riwpgpe",
        iterations=4,
        seed=0,
        run_dir=tmp_path / "ref",
        overrides={"trials": 2, "duration": 0.5, "recursions": 1},
        progress=None,
        record=False,
    )
    assert [r["returns"] for r in got] == [r["returns"] for r in ref["iterations"]]


def test_a_full_disk_while_the_summary_is_written_is_one_line_and_resumes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import errno

    from rpgpe_learner.runtime import loop

    real, calls = loop.write_json, {"n": 0}

    def full(path: Path, doc: dict[str, object]) -> None:
        calls["n"] += 1
        if calls["n"] == 3:  # the summary after iteration 1 (the first is the run's start)
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        real(path, doc)

    monkeypatch.setattr(loop, "write_json", full)
    run = tmp_path / "r"
    sets = ["--set", "trials=2", "--set", "duration=0.2", "--set", "recursions=1", "--quiet"]
    assert cli.main(["learn", "--no-media", "--iterations", "3", "--run-dir", str(run), *sets]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "No space left on device" in err and "--resume" in err
    monkeypatch.setattr(loop, "write_json", real)
    assert cli.main(["learn", "--no-media", "--resume", str(run), "--quiet"]) == 0
    assert len(json.loads((run / "summary.json").read_text())["iterations"]) == 3


def test_progress_reaches_a_pipe_line_by_line(tmp_path: Path) -> None:
    """``rpgpe learn > log`` (or ``| tee``): each progress line arrives as its iteration ends,
    not all at the end, with PYTHONUNBUFFERED unset as in a plain shell (issue 24)."""
    import subprocess
    import sys
    import time

    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    cmd = [sys.executable, "-m", "rpgpe_learner.cli", "learn", "--no-media", "--iterations", "8",
           "--run-dir", str(tmp_path / "r"), "--no-record", "--set", "trials=4",
           "--set", "recursions=2"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env)
    assert proc.stdout is not None
    seen = [(time.monotonic(), line) for line in proc.stdout]
    assert proc.wait() == 0
    first = next(t for t, line in seen if line.startswith("iter    1/8"))
    last = next(t for t, line in seen if line.startswith("iter    8/8"))
    assert last - first > 1.0, "the iterations' lines came all at once, at the end"


def test_help_that_helps(capsys: pytest.CaptureFixture[str]) -> None:
    """``rpgpe --help`` is plain text; ``learn --help`` gives --transport's default; ``replay
    --help`` shows the player's options, also after another option (issue 24, item 3)."""
    for argv in (["--help"], ["learn", "--help"]):
        with pytest.raises(SystemExit) as done:
            cli.main(argv)
        assert done.value.code == 0
    out = capsys.readouterr().out
    assert "``" not in out and "::" not in out and "rpgpe reproduce fig4" in out
    assert "inprocess (default)" in out
    for argv in (["replay", "--help"], ["replay", "--rate", "1.0", "--help"]):
        with pytest.raises(SystemExit) as done:
            cli.main(argv)
        assert done.value.code == 0
        text = capsys.readouterr().out
        assert text.startswith("usage: rpgpe replay") and "--handshake" in text, argv


@pytest.mark.parametrize("transport", ["inprocess", "ros"])
def test_a_rejected_set_starts_nothing_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], transport: str
) -> None:
    """A --set the task refuses is one line, before the start line and the run directory
    (issue 24, item 4)."""
    run = tmp_path / "r"
    for bad in ("foo=1", "recursions=abc"):
        code = cli.main(
            ["learn", "--no-media", "--transport", transport, "--run-dir", str(run), "--set", bad]
        )
        out, err = capsys.readouterr()
        assert code == 2 and err.count("\n") == 1 and "cartpole task parameters" in err, err
        assert out == ""
        assert not run.exists()


@pytest.mark.parametrize("transport", ["inprocess", "ros"])
@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--iterations", str(10**23)], "--iterations: expected an integer 1..1000000"),
        (["--iterations", "1e23"], "--iterations: expected an integer 1..1000000, got '1e23'"),
        (["--seed", str(2**64)], "--seed: expected an integer 0..9223372036854775807"),
        (["--seed", "-1"], "--seed: expected an integer 0..9223372036854775807"),
    ],
)
def test_out_of_range_numbers_are_refused_before_anything_starts(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    transport: str,
    args: list[str],
    message: str,
) -> None:
    """The same bounds for both transports, checked by the command line: over ROS a seed of
    2**64 used to reach learner_node, which died after seconds (issue 23, item 6)."""
    run = tmp_path / "r"
    with pytest.raises(SystemExit) as done:
        cli.main(["learn", "--no-media", "--transport", transport, "--run-dir", str(run), *args])
    assert done.value.code == 2
    out, err = capsys.readouterr()
    assert message in err.splitlines()[-1], err
    assert out == "" and not run.exists()


def test_the_largest_seed_is_a_run(tmp_path: Path) -> None:
    """2**63 - 1, the bound, runs (in-process, one iteration of a short trial)."""
    run = tmp_path / "r"
    code = cli.main(
        ["learn", "--no-media", "--seed", str(2**63 - 1), "--iterations", "1", "--run-dir",
         str(run), "--no-record", "--quiet", "--set", "duration=0.1", "--set",
         "success_window=0.05"]
    )  # fmt: skip
    assert code == 0
    assert json.loads((run / "summary.json").read_text())["seed"] == 2**63 - 1


def test_run_directories_that_are_files_or_missing_are_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    afile = tmp_path / "afile"
    afile.write_text("not a run")
    for args, message in [
        (["--resume", str(afile)], f"--resume: expected a run directory, got the file '{afile}'"),
        (["--resume", str(tmp_path / "none")], "--resume: expected a run directory, got"),
        (["--run-dir", str(afile)], f"--run-dir: expected a directory, got the file '{afile}'"),
    ]:
        with pytest.raises(SystemExit) as done:
            cli.main(["learn", "--no-media", *args])
        assert done.value.code == 2
        err = capsys.readouterr().err
        assert message in err.splitlines()[-1], err
    assert afile.read_text() == "not a run"


@pytest.mark.parametrize(
    ("summary", "message"),
    [
        ('{"task": "cartpole", "iterations": [{"iteration": 0, "tri', "expected the JSON of"),
        ('{"task": "cartpole", "seed": 0, "iterations": []}', "expected the keys ['method']"),
        ("[1, 2]", "expected a JSON object, got list"),
    ],
)
def test_a_cut_or_foreign_summary_is_one_line_naming_the_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], summary: str, message: str
) -> None:
    """A summary cut by a crash (100 bytes), one without "method", one that is not an
    object: one line naming the file and exit 2, never a traceback; the file stays."""
    run = tmp_path / "r"
    run.mkdir()
    (run / "summary.json").write_text(summary)
    code = cli.main(["learn", "--no-media", "--resume", str(run)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err
    assert err.startswith(f"rpgpe: error: {run / 'summary.json'}: ") and message in err
    assert (run / "summary.json").read_text() == summary


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["soak", "--interval", "0"], "--interval: expected a finite number > 0, got 0.0"),
        (["soak", "--interval", "-1"], "--interval: expected a finite number > 0, got -1.0"),
        (["soak", "--duration", "nan"], "--duration: expected a finite number > 0, got nan"),
        (["estop", "--domain-id", "999"], "--domain-id: expected a ROS domain id 0..232, got 999"),
        (["evaluate", "x", "--seed", str(2**63)], "--seed: expected an integer 0.."),
    ],
)
def test_soak_estop_and_evaluate_refuse_bad_numbers(
    capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    with pytest.raises(SystemExit) as done:
        cli.main(args)
    assert done.value.code == 2
    assert message in capsys.readouterr().err.splitlines()[-1]


def test_an_exported_domain_beyond_dds_is_one_line_for_estop(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Fast DDS printed its raw port error for ROS_DOMAIN_ID=999; now one line, exit 2."""
    for value, message in [("999", "expected 0..232, got 999"), ("x", "expected an integer")]:
        monkeypatch.setenv("ROS_DOMAIN_ID", value)
        assert cli.main(["estop"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"ROS_DOMAIN_ID: {message}" in err, err


def _learn(run: Path, iterations: int, method: str, overrides: dict[str, object]) -> None:
    from rpgpe_learner.runtime import loop

    loop.learn(task_name="cartpole", method=method, iterations=iterations, seed=0,
               run_dir=run, overrides=overrides, progress=None)  # fmt: skip


@pytest.mark.parametrize(("method", "where"), [("riwpgpe", "first"), ("model", "middle")])
def test_a_damaged_bag_before_the_last_iteration_runs_again_and_the_run_goes_on(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], method: str, where: str
) -> None:
    """Issue 23, item 2: a bag damaged in the first or a middle iteration (the last one is
    the test above) is moved aside, its trial runs again with the parameters it had, its
    return is checked against summary.json's, and the resumed run is the uninterrupted
    one, return for return; a return that does not match is refused in one line, nothing
    of the run lost. The learned model fits itself again from the bag written again."""
    small: dict[str, object] = {"trials": 2, "recursions": 1, "reuse": 2}
    if method == "model":
        small = {"trials": 2, "model_generations": 2, "model_population": 4, "model_starts": 2}
    whole, run = tmp_path / "whole", tmp_path / "r"
    _learn(whole, 4, method, small)  # (loop.learn: the CLI's plots and video cost seconds)
    _learn(run, 3, method, small)
    k = {"first": 0, "middle": 1}[where]
    name = f"iter{k:04d}_trial01"
    bag = run / "episodes" / name / f"{name}.mcap"
    bag.write_bytes(bag.read_bytes()[: bag.stat().st_size // 2])
    capsys.readouterr()
    assert cli.main(["learn", "--no-media", "--resume", str(run), "--iterations", "4"]) == 0
    out = capsys.readouterr().out
    assert f"moved {name} to quarantine/{name}" in out, out
    assert (
        f"resume: iteration {k}: trial(s) [1] ran again: the returns summary.json recorded" in out
    )
    after = json.loads((run / "summary.json").read_text())
    want = json.loads((whole / "summary.json").read_text())
    assert [r["returns"] for r in after["iterations"]] == [r["returns"] for r in want["iterations"]]
    assert after["final_mean_policy"]["return"] == want["final_mean_policy"]["return"]
    assert bag.exists() and (run / "quarantine" / name).is_dir()
    if method == "model":  # the rest does not depend on the method
        return
    # a second resume finds every bag whole: nothing runs again
    assert cli.main(["learn", "--no-media", "--resume", str(run), "--iterations", "4"]) == 0
    assert "ran again" not in capsys.readouterr().out
    # a run whose recorded return the re-run does not give: refused, nothing lost
    doc = json.loads((run / "summary.json").read_text())
    doc["iterations"][k]["returns"][1] += 1.0
    (run / "summary.json").write_text(json.dumps(doc))
    bag.write_bytes(bag.read_bytes()[: bag.stat().st_size // 2])
    kept = sorted(p.name for p in (run / "episodes").iterdir())
    assert cli.main(["learn", "--no-media", "--resume", str(run), "--iterations", "5"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "does not reproduce the run" in err, err
    assert json.loads((run / "summary.json").read_text()) == doc
    assert sorted(p.name for p in (run / "episodes").iterdir()) == [n for n in kept if n != name]


def test_a_cut_summary_is_rebuilt_from_run_json_and_the_bags(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Issue 23, item 2: summary.json cut to 100 bytes; --resume moves it aside, rebuilds it
    from run.json (written when the run began) and the bags (the held tells evaluated
    again), and the run ends as the uninterrupted one, return for return. Without run.json
    it stays one line naming the file."""
    whole, run = tmp_path / "whole", tmp_path / "r"
    _learn(whole, 4, "riwpgpe", {"trials": 2, "recursions": 1, "reuse": 2})
    _learn(run, 3, "riwpgpe", {"trials": 2, "recursions": 1, "reuse": 2})
    head = json.loads((run / "run.json").read_text())
    assert head["seed"] == 0 and "iterations" not in head
    path = run / "summary.json"
    path.write_bytes(path.read_bytes()[:100])
    capsys.readouterr()
    assert cli.main(["learn", "--no-media", "--resume", str(run), "--iterations", "4"]) == 0
    out = capsys.readouterr().out
    assert "summary.json not JSON" in out and "moved to quarantine/summary.json" in out, out
    after = json.loads(path.read_text())
    want = json.loads((whole / "summary.json").read_text())
    assert [r["returns"] for r in after["iterations"]] == [r["returns"] for r in want["iterations"]]
    assert after["final_mean_policy"]["return"] == want["final_mean_policy"]["return"]
    assert len((run / "quarantine" / "summary.json").read_bytes()) == 100
    (run / "run.json").unlink()  # a run older than run.json gets one when resumed
    assert (
        cli.main(["learn", "--no-media", "--resume", str(run), "--iterations", "4", "--quiet"]) == 0
    )
    assert json.loads((run / "run.json").read_text()) == head
    (run / "run.json").unlink()
    path.write_bytes(path.read_bytes()[:100])
    assert cli.main(["learn", "--no-media", "--resume", str(run), "--iterations", "5"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "summary.json" in err and "run.json" in err, err


@pytest.mark.parametrize("hold_kl", [0.5, math.inf])
def test_a_row_lost_with_the_kill_is_rebuilt_whole(tmp_path: Path, hold_kl: float) -> None:
    """Issue 23, item 5: a run killed after an iteration's bags and before its summary row
    (its mean-policy evaluation, say): --resume rebuilds the row with its returns, its
    successes and its mean policy's evaluation, as the uninterrupted run has them, whether
    or not the learner holds its mean after a success."""
    from rpgpe_learner.runtime.resume import resume_run

    small: dict[str, object] = {"trials": 2, "recursions": 1, "reuse": 2, "hold_kl": hold_kl}
    whole = tmp_path / "whole"
    _learn(whole, 3, "riwpgpe", small)
    want = json.loads((whole / "summary.json").read_text())["iterations"]
    run = tmp_path / "r"
    _learn(run, 3, "riwpgpe", small)
    doc = json.loads((run / "summary.json").read_text())
    doc["iterations"] = doc["iterations"][:1]  # rows 1 and 2 lost
    (run / "summary.json").write_text(json.dumps(doc))
    got = resume_run(run, progress=None)["iterations"]
    keys = ("returns", "successes", "mean_policy_return", "mean_policy_success", "valid")
    for k in (1, 2):
        assert {key: got[k].get(key) for key in keys} == {key: want[k][key] for key in keys}, k


def test_an_evaluation_that_stays_invalid_stops_the_run_and_it_resumes(tmp_path: Path) -> None:
    """Issue 23, item 5: a mean-policy evaluation with no valid trial (after the backend's
    retries) stops the run before the iteration is told or recorded, as an invalid trial
    does, instead of going on with a null evaluation and exit 0; --resume then completes
    the run as the uninterrupted one."""
    from rpgpe_learner.learning.tasks import make_task
    from rpgpe_learner.runtime import loop, workers
    from rpgpe_learner.runtime.resume import resume_run

    small: dict[str, object] = {"trials": 2, "recursions": 1, "reuse": 2}
    real = workers.make_backend(make_task("cartpole", small), log=True)

    class EvaluationFails:  # the real backend, its evaluation of iteration 1 invalid
        def __getattr__(self, name: str) -> object:
            if name == "extra_rows":  # evaluations run on their own
                raise AttributeError(name)
            return getattr(real, name)

        def run(self, iteration: int, params: Any, explorer: object = None) -> Any:
            batch = real.run(iteration, params, explorer)
            if iteration == 1 and params.shape[0] == 1:
                batch.valid[:] = False
            return batch

    run = tmp_path / "r"
    try:
        with pytest.raises(loop.IterationIncomplete, match="the mean policy's evaluation"):
            loop.learn(task_name="cartpole", method="riwpgpe", iterations=3, seed=0,
                       run_dir=run, overrides=small, backend=EvaluationFails(),
                       progress=None)  # type: ignore[arg-type]  # fmt: skip
    finally:
        workers.close_backend(real)
    assert len(json.loads((run / "summary.json").read_text())["iterations"]) == 1
    whole = tmp_path / "whole"
    _learn(whole, 3, "riwpgpe", small)
    got = resume_run(run, progress=None)["iterations"]
    want = json.loads((whole / "summary.json").read_text())["iterations"]
    assert [r["returns"] for r in got] == [r["returns"] for r in want]
    assert [r["mean_policy_return"] for r in got] == [r["mean_policy_return"] for r in want]
