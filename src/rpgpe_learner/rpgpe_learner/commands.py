"""What each ``rpgpe`` command does once its arguments are parsed (``cli`` parses them and
turns the failures into one line and an exit code): ``COMMANDS`` maps a command's name to
its function."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

#: how to judge a return, after it on the last lines of ``rpgpe learn``
RETURN_SCALE = {
    "cartpole": " (of at most 632: the pole upright from the start; a swing-up that holds it "
    "scores about 400)",
    "basketball": " (of at most 100: the ball through the goal centre, less the arm's control "
    "cost; at the ring's edge, 0.23 m off the centre, the terminal reward is 77)",
}


def _workers(args: argparse.Namespace, task: str) -> int:
    """--workers, else for the basketball the CPUs this process may use and for the
    cart-pole 1: its step costs mostly per batch, not per trial, so a split batch gained
    nothing on 2 cores (README, "Measured performance")."""
    if args.workers is not None:
        return int(args.workers)
    from rpgpe_learner.runtime.workers import default_workers

    return default_workers() if task == "basketball" else 1


def _run_task(run_dir: Path) -> str:
    """The task of the run in ``run_dir`` ('' when its summary cannot be read: resume_run
    reports that)."""
    try:
        return str(json.loads((Path(run_dir) / "summary.json").read_text()).get("task", ""))
    except (OSError, ValueError, AttributeError):
        return ""


def cmd_live(args: argparse.Namespace) -> int:
    from rpgpe_learner.views.live import LAYOUT_DIR, LiveView

    view = LiveView(
        args.run_dir,
        host=args.host,
        port=args.port,
        episodes=not args.no_episodes,
        loop=not args.no_loop,
    )
    print(
        f"rpgpe live: {args.run_dir} on ws://{args.host}:{view.port} (Foxglove: open a "
        f"connection to it, import the layout {LAYOUT_DIR}/foxglove_<task>.json); Ctrl-C stops"
    )
    if not (args.run_dir / "summary.json").exists():
        print(f"rpgpe live: waiting for {args.run_dir / 'summary.json'}")
    try:
        view.serve(until_done=args.until_done, progress=print)
    except KeyboardInterrupt:
        pass  # the normal way to stop a server
    finally:
        view.close()
    return 0


@contextlib.contextmanager
def _live_view(port: int | None, run_dir: Path) -> Iterator[None]:
    """``rpgpe learn --live PORT``: the run served to Foxglove while it learns."""
    if port is None:
        yield
        return
    from rpgpe_learner.views.live import LAYOUT_DIR, start_in_thread

    view, stop = start_in_thread(run_dir, port)
    print(
        f"rpgpe: live view of {run_dir} on {view.url} until the run ends (layouts: "
        f"{LAYOUT_DIR}/foxglove_<task>.json)"
    )
    try:
        yield
    finally:
        stop.set()
        view.close()


def cmd_learn(args: argparse.Namespace) -> int:
    from rpgpe_learner.learning import learners, tasks
    from rpgpe_learner.runtime import loop

    overrides = dict(args.set)
    if args.resume is not None:
        from rpgpe_learner.runtime.resume import repair_summary, resumable_summary, resume_run

        given = [
            f"--{name.replace('_', '-')}"
            for name in ("task", "method", "seed", "run_dir")
            if getattr(args, name) is not None
        ] + (["--set"] if args.set else [])
        if given:
            raise ValueError(
                f"--resume: expected only --iterations, --no-record and --quiet beside it (a "
                f"run continues with its own task, method, seed and parameters), got "
                f"{', '.join(given)}"
            )
        repair_summary(args.resume, None if args.quiet else print)
        done = _iterations_done(args.resume)
        if args.iterations is not None and args.iterations < done:
            raise ValueError(
                f"--iterations: expected at least the {done} iterations {args.resume} has done "
                f"(the total to reach), got {args.iterations}"
            )

        with _live_view(args.live, args.resume):
            if resumable_summary(args.resume).get("transport") == "ros":
                from rpgpe_learner.ros.transport import resume_over_ros

                summary = resume_over_ros(
                    args.resume,
                    iterations=args.iterations,
                    record=not args.no_record,
                    progress=None if args.quiet else print,
                    **({} if args.domain_id is None else {"domain_id": args.domain_id}),
                )
            else:
                summary = resume_run(
                    args.resume,
                    iterations=args.iterations,
                    record=not args.no_record,
                    progress=None if args.quiet else print,
                    workers=_workers(args, _run_task(args.resume)),
                )
        run_dir = args.resume
    else:
        defaults = tasks.learner_defaults()
        task = args.task or defaults.get("task", "cartpole")
        method = args.method or defaults.get("method", "riwpgpe")
        iterations = args.iterations or int(defaults.get("iterations", 100))
        seed = args.seed if args.seed is not None else int(defaults.get("seed", 0))
        run_dir = args.run_dir or Path("runs") / f"{task}_{method}_seed{seed}"
        # the task's parameters (--set) checked before anything starts or is written: a
        # rejected one is one line, with no start line and no empty run directory
        tasks.make_task(task, overrides)
        if method not in learners.METHODS:
            raise ValueError(f"method: expected one of {learners.METHODS}, got {method!r}")
        if (run_dir / "summary.json").exists():
            print(
                f"rpgpe: {run_dir} already holds a run; use --resume {run_dir} to continue it "
                "or choose another --run-dir",
                file=sys.stderr,
            )
            return 2
        if args.transport == "ros":
            from rpgpe_learner.ros.transport import learn_over_ros

            if args.workers is not None:
                raise ValueError(
                    "--workers: expected only with --transport inprocess (over ROS each "
                    "robot is one sim_node), got it with --transport ros"
                )

            with _live_view(args.live, run_dir):
                summary = learn_over_ros(
                    task_name=task,
                    method=method,
                    iterations=iterations,
                    seed=seed,
                    run_dir=run_dir,
                    record=not args.no_record,
                    overrides=overrides,
                    progress=None if args.quiet else print,
                    profile=args.profile,
                    domain_id=args.domain_id,
                )
        else:
            print(
                f"rpgpe: {task} / {method} / seed {seed}: {iterations} iterations "
                f"in-process -> {run_dir}"
            )
            with _live_view(args.live, run_dir):
                summary = loop.learn(
                    task_name=task,
                    method=method,
                    iterations=iterations,
                    seed=seed,
                    run_dir=run_dir,
                    record=not args.no_record,
                    overrides=overrides,
                    progress=None if args.quiet else print,
                    workers=_workers(args, task),
                )
    last = summary["iterations"][-1]
    print(
        f"rpgpe: done: {last['trials_so_far']} trials, last mean return "
        f"{last['mean_return']:.3f}{RETURN_SCALE[summary['task']]}, success "
        f"{100 * last['success_rate']:.0f}%"
    )
    final = summary.get("final_mean_policy")
    if final is not None and final.get("return") is not None:
        yes, no = {
            "cartpole": ("holds the pole up", "does not hold the pole up yet"),
            "basketball": ("scores", "does not score yet"),
        }[summary["task"]]
        verdict = f"it {yes}" if final["success"] else f"it {no}"
        print(
            f"rpgpe: mean policy (no exploration) after {final['after_trials']} trials: return "
            f"{final['return']:.3f}; {verdict}"
        )
        if not final["success"] and not args.no_record:  # its episodes let it go on
            more = 2 * int(final["after_iterations"])
            print(
                f"rpgpe: to learn on from here: rpgpe learn --resume {run_dir} --iterations {more}"
            )
    if getattr(args, "no_media", False):
        print(f"rpgpe: no plot or video (--no-media): rpgpe plot / rpgpe video {run_dir}")
    else:
        _media(run_dir, summary, final)
    print(f"rpgpe: summary: {run_dir / 'summary.json'}")
    if not args.no_record:
        print(f"rpgpe: episode bags: {run_dir / 'episodes'}")
    return 0


def _media(run_dir: Path, summary: dict[str, Any], final: dict[str, Any] | None) -> None:
    """The end of ``rpgpe learn``: the learning curve, the swing-up picture and the video."""
    try:
        from rpgpe_learner.views.plots import plot_run

        png = plot_run(run_dir)
        print(f"rpgpe: learning curve: {png}")
        if summary["task"] == "cartpole" and final is not None:
            from rpgpe_learner.views.show import show_run

            print(f"rpgpe: the mean policy's swing-up: {show_run(run_dir)}")
    except ImportError as exc:  # matplotlib missing: the run itself is complete
        print(f"rpgpe: no plot ({exc})", file=sys.stderr)
    if final is not None:
        from rpgpe_learner.views.video import VideoError, video_run

        try:
            print(f"rpgpe: the mean policy on video: {video_run(run_dir)}")
        except VideoError as exc:  # e.g. no MP4 encoder: the run itself is complete
            print(f"rpgpe: no video ({exc})", file=sys.stderr)


def _iterations_done(run_dir: Path) -> int:
    import json

    try:
        doc = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        return 0  # resume_run says what is wrong with the directory
    if not isinstance(doc, dict):
        return 0  # likewise
    return len(doc.get("iterations") or [])


def cmd_reproduce(args: argparse.Namespace) -> int:
    from rpgpe_learner.experiments import reproduce

    seeds, iterations, shots = args.seeds, args.iterations, args.test_shots
    if args.smoke:
        seeds, iterations, shots = 1, args.iterations or 2, min(shots, 2)
    stem = args.experiment + (f"_{args.task}" if args.task else "")
    stem += "_paper" if args.variant == "paper" else ""
    out = args.out or Path("results") / (stem + ("_smoke" if args.smoke else ""))
    if args.address is not None and args.engine != "ray":
        raise ValueError(f"--address: expected only with --engine ray, got {args.engine}")
    if args.report:
        print(reproduce.report(args.experiment, out, results=args.results), end="")
        return 0
    reproduce.run_experiment(
        args.experiment,
        out,
        seeds=seeds,
        iterations=iterations,
        workers=args.workers,
        test_shots=shots,
        test_noise=args.test_noise,
        variant=args.variant,
        task=args.task,
        tuning_seeds=(100,) if args.smoke else None,
        engine=args.engine,
        address=args.address,
        record=args.record,
        results=args.results,
    )
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    from rpgpe_learner.experiments import evaluate

    res = evaluate.evaluate_run(
        args.run_dir,
        trials=args.trials,
        torque_noise=args.torque_noise,
        seed=args.seed,
        perturb=args.perturb,
    )
    print(evaluate.format_result(res))
    print(f"rpgpe evaluate: saved {Path(args.run_dir) / 'evaluation.json'}")
    if res["task"] == "basketball" and "_joints" in res:
        png = evaluate.plot_saved_joint_spread(args.run_dir)
        print(f"rpgpe evaluate: the joint angles over the shots (Fig. 11): {png}")
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    from rpgpe_learner.views.show import show_run

    print(f"rpgpe show: {show_run(args.run_dir, args.out)}")
    return 0


def cmd_video(args: argparse.Namespace) -> int:
    from rpgpe_learner.views.video import video_run

    path = video_run(
        args.run_dir,
        iteration=args.iteration,
        trial=args.trial,
        episode=args.episode,
        out=args.out,
        fps=args.fps,
        speed=args.speed,
    )
    print(f"rpgpe video: {path}")
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from rpgpe_learner.views.plots import plot_run

    print(plot_run(args.run_dir))
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from rpgpe_learner.benchmarks import suite

    return suite.main(args.what)


def cmd_estop(args: argparse.Namespace) -> int:
    import os

    from rpgpe_learner.ros.estop import set_estop

    domain = args.domain_id
    if domain is None:
        exported = os.environ.get("ROS_DOMAIN_ID", "").strip() or "0"
        try:
            domain = int(exported)
        except ValueError:
            raise ValueError(f"ROS_DOMAIN_ID: expected an integer, got {exported!r}") from None
        if not 0 <= domain <= 232:
            raise ValueError(f"ROS_DOMAIN_ID: expected 0..232, got {domain}")
    seconds = set_estop(not args.release, domain_id=domain)
    what = "released" if args.release else "ENGAGED"
    print(f"rpgpe estop: {what} on domain {domain} (confirmed in {seconds:.2f} s)")
    return 0


def cmd_soak(args: argparse.Namespace) -> int:
    from rpgpe_learner.benchmarks.soak import soak as run_soak

    r = run_soak(
        args.out,
        trials=args.trials,
        duration=args.duration,
        seed=args.seed,
        interval=args.interval,
    )
    lost = r["episodes_with_lost_messages"]
    print(
        f"rpgpe soak: {r['trials']} trials in {r['wall_s']:.0f} s; s per trial "
        f"{r['seconds_per_trial']['first']:.3f} -> {r['seconds_per_trial']['last']:.3f}; "
        + "; ".join(f"{n} {g['first']:.0f} -> {g['last']:.0f} MiB" for n, g in r["rss_mib"].items())
        + f"; {len(lost)} of {r['episodes_checked']} bags with lost messages; "
        f"{r['invalid_trials']} invalid trials -> {args.out / 'soak.json'}, "
        f"{args.out / 'soak.png'}"
    )
    return 1 if lost or r["invalid_trials"] else 0


#: the function of each command
COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "learn": cmd_learn,
    "reproduce": cmd_reproduce,
    "evaluate": cmd_evaluate,
    "show": cmd_show,
    "video": cmd_video,
    "live": cmd_live,
    "plot": cmd_plot,
    "bench": cmd_bench,
    "estop": cmd_estop,
    "soak": cmd_soak,
}
