"""The ``rpgpe`` command line: its arguments, and each failure as one line and an exit code
(2: the arguments or a file; 1: the run, after what was completed is saved). What each
command does is in :mod:`rpgpe_learner.commands`.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from rpgpe_learner.commands import COMMANDS
from rpgpe_learner.experiments.protocol import ROBUSTNESS_PERTURBATION
from rpgpe_learner.experiments.reproduce import EXPERIMENTS, REGISTRY
from rpgpe_learner.learning.learners import METHODS
from rpgpe_learner.learning.tasks import TASKS

_PERTURBATION = ROBUSTNESS_PERTURBATION["cartpole"]
#: ``rpgpe --help``'s epilog
EXAMPLES = """examples:
  rpgpe learn --task cartpole --method riwpgpe --iterations 50 --seed 0 --run-dir runs/cp
  rpgpe learn --task cartpole --transport ros --iterations 2 --run-dir runs/cp_ros
  rpgpe learn --resume runs/cp --iterations 80
  rpgpe evaluate runs/cp --trials 20 --torque-noise 0.02 --perturb
  rpgpe show runs/cp
  rpgpe video runs/cp
  rpgpe live runs/cp --port 8765
  rpgpe plot runs/cp
  rpgpe replay runs/cp --rate 0.5
  rpgpe reproduce fig4 --out results/fig4
  rpgpe bench all

'rpgpe COMMAND --help' describes each command."""


def _int_at_least(minimum: int, what: str, maximum: int | None = None) -> Any:
    """An argparse type: an integer >= ``minimum`` (and <= ``maximum``), else a message
    naming ``what``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if value < minimum or (maximum is not None and value > maximum):
            raise argparse.ArgumentTypeError(f"expected {what}, got {value}")
        return value

    return parse


_positive_int = _int_at_least(1, "a positive integer")
_nonneg_int = _int_at_least(0, "an integer >= 0")
#: the most iterations a run may ask for: 10**7 trials at N = 10, years of robot time; the
#: same bound for both transports (learner_node's parameters are 64-bit integers)
MAX_ITERATIONS = 1_000_000
_iterations = _int_at_least(1, f"an integer 1..{MAX_ITERATIONS}", MAX_ITERATIONS)
#: seeds are ROS integer parameters over ROS (64-bit, signed): one range for both transports
MAX_SEED = 2**63 - 1
_seed = _int_at_least(0, f"an integer 0..{MAX_SEED} (2**63 - 1)", MAX_SEED)
#: the DDS domain ids Fast DDS can open (its ports pass 65535 beyond): an e-stop reaches a
#: run on any of them (``learn --domain-id`` keeps to 0..101, ros.transport)
_domain_id = _int_at_least(0, "a ROS domain id 0..232", 232)


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {value}")
    return value


def _run_dir(text: str) -> Path:
    """A directory that is there or can be made: not an existing file."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"expected a directory, got the file {text!r}")
    return path


def _existing_run(text: str) -> Path:
    """A run directory that is there."""
    path = Path(text)
    if not path.exists():
        raise argparse.ArgumentTypeError(f"expected a run directory, got {text!r}: no such path")
    if not path.is_dir():
        raise argparse.ArgumentTypeError(f"expected a run directory, got the file {text!r}")
    return path


def _port(text: str) -> int:
    value = _nonneg_int(text)
    if value > 65535:
        raise argparse.ArgumentTypeError(f"expected a TCP port 0-65535, got {value}")
    return int(value)


def _fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {value}")
    return value


def _override(text: str) -> tuple[str, Any]:
    import yaml

    if "=" not in text:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE (a task parameter), got {text!r}")
    key, value = text.split("=", 1)
    return key.strip(), yaml.safe_load(value)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rpgpe",
        description="R-IW-PGPE humanoid motor learning (Sugimoto et al. 2016).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=EXAMPLES,
    )
    sub = parser.add_subparsers(dest="command", required=True)

    learn = sub.add_parser("learn", help="run a learning experiment")
    learn.add_argument("--task", choices=TASKS, default=None, help="default: cartpole")
    learn.add_argument("--method", choices=METHODS, default=None, help="default: riwpgpe")
    learn.add_argument(
        "--iterations",
        type=_iterations,
        default=None,
        help="total iterations of N trials (default: learner_node.yaml)",
    )
    learn.add_argument("--seed", type=_seed, default=None, help="default: 0")
    learn.add_argument(
        "--transport",
        choices=("inprocess", "ros"),
        default="inprocess",
        help="inprocess (default): every core in this process; ros: sim_node, bridge_node "
        "(or tracker_node) and learner_node as separate ROS 2 processes",
    )
    learn.add_argument(
        "--profile",
        choices=("sim", "hardware"),
        default="sim",
        help="with --transport ros: 'hardware' leaves sim_node out and uses the drivers' "
        "topics (config/hardware.yaml)",
    )
    learn.add_argument(
        "--domain-id",
        type=_nonneg_int,
        default=None,
        help="ROS_DOMAIN_ID of the run, 0..101 (default: an exported ROS_DOMAIN_ID, else a "
        "free domain found by probing; --resume reuses the run's own)",
    )
    learn.add_argument("--run-dir", type=_run_dir, default=None, help="output directory")
    learn.add_argument(
        "--resume",
        type=_existing_run,
        default=None,
        metavar="DIR",
        help="continue the run in DIR from its recorded episodes",
    )
    learn.add_argument("--no-record", action="store_true", help="do not write episode bags")
    learn.add_argument(
        "--no-media",
        action="store_true",
        help="at the end, no learning-curve plot, swing-up picture or video (rpgpe plot and "
        "rpgpe video make them later)",
    )
    learn.add_argument(
        "--set",
        type=_override,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a task parameter, e.g. --set recursions=10",
    )
    learn.add_argument("--quiet", action="store_true", help="no per-iteration progress lines")
    learn.add_argument(
        "--workers",
        type=_positive_int,
        default=None,
        help="in-process: processes that run each batch's trials (the same results with any "
        "number; default: the usable CPUs for the basketball, 1 for the cart-pole)",
    )
    learn.add_argument(
        "--live",
        type=_port,
        default=None,
        metavar="PORT",
        help="serve the run to Foxglove on ws://127.0.0.1:PORT while it learns (rpgpe live)",
    )

    rep = sub.add_parser(
        "reproduce",
        help="run an experiment of docs/results.md (in-process), or print its tables",
        description="Run (or resume) an experiment of docs/results.md in-process and print its "
        "tables; with --report, print the tables of a complete one from its files. "
        "Experiments: " + "; ".join(f"{name}: {e.question}" for name, e in REGISTRY.items()) + ".",
    )
    rep.add_argument("experiment", choices=EXPERIMENTS)
    rep.add_argument(
        "--variant",
        choices=("mis", "paper"),
        default="mis",
        help="estimator of the PGPE family: mis (default) or paper (eq. 4-7 as written)",
    )
    rep.add_argument(
        "--task",
        choices=TASKS,
        default=None,
        help="ablation only: the task (default cartpole)",
    )
    rep.add_argument(
        "--seeds",
        type=_positive_int,
        default=None,
        help="seeds per curve (default 5; fixed by the protocol of wide_tuning, more_seeds, "
        "batch5_peers and tuned_reuse)",
    )
    rep.add_argument(
        "--iterations",
        type=_positive_int,
        default=None,
        help="iterations per run (default 100; fixed likewise)",
    )
    rep.add_argument(
        "--workers",
        type=_positive_int,
        default=None,
        help="parallel runs (default: the number of cores)",
    )
    rep.add_argument(
        "--test-shots",
        type=_positive_int,
        default=50,
        help="basketball: shots with the final parameters (50)",
    )
    rep.add_argument(
        "--test-noise",
        type=_fraction,
        default=0.02,
        help="basketball test shots: torque noise, a fraction of each joint's torque limit "
        "(0.02; 0 = the exact simulated robot)",
    )
    rep.add_argument("--out", type=Path, default=None, help="default: results/<experiment>")
    rep.add_argument(
        "--engine",
        choices=("local", "ray"),
        default="local",
        help="local: a process pool on this machine (default); ray: one task per run on a "
        "Ray cluster (--address; default a local Ray instance), results written here",
    )
    rep.add_argument(
        "--address", default=None, help="with --engine ray: the cluster, e.g. auto or HOST:6379"
    )
    rep.add_argument(
        "--smoke", action="store_true", help="a few iterations of one seed, to check the pipeline"
    )
    rep.add_argument(
        "--report",
        action="store_true",
        help="print the tables of the complete experiment in --out from its files (runs and "
        "writes nothing)",
    )
    rep.add_argument(
        "--results",
        type=Path,
        default=Path("results"),
        help="where the experiments that this one reads are (default: results)",
    )
    rep.add_argument(
        "--record",
        action="store_true",
        help="record every episode to MCAP in the run directories, as rpgpe learn does (off "
        "by default: up to 1 MiB per cart-pole trial, 20 MiB per basketball trial; checked "
        "against the free disk first)",
    )

    ev = sub.add_parser(
        "evaluate", help="run a run's current mean policy without exploration (in-process)"
    )
    ev.add_argument("run_dir", type=Path)
    ev.add_argument(
        "--trials",
        type=_positive_int,
        default=None,
        help="trials of the mean policy (default: 50 shots for the basketball, 1 cart-pole "
        "trial: the simulation is deterministic)",
    )
    ev.add_argument(
        "--torque-noise",
        type=_fraction,
        default=0.0,
        help="execution noise: Gaussian torque disturbance per joint and 2 ms step, this "
        "fraction of the joint's torque limit (default 0: the exact simulated robot)",
    )
    ev.add_argument(
        "--perturb",
        action="store_true",
        help="start each trial from a perturbed initial state, the final-robustness "
        "criterion's (docs/results.md): uniform within "
        + ", ".join(f"{k.replace('_', ' ')} +-{v:g}" for k, v in _PERTURBATION.items())
        + " (cart-pole; rad, rad/s)",
    )
    ev.add_argument(
        "--seed", type=_seed, default=0, help="seed of the noise and the perturbation (0)"
    )

    show = sub.add_parser(
        "show", help="picture of the swing-up of a cart-pole run's mean policy (swing_up.png)"
    )
    show.add_argument("run_dir", type=Path)
    show.add_argument("--out", type=Path, default=None, help="default: RUN_DIR/swing_up.png")

    video = sub.add_parser(
        "video",
        help="film a run's mean policy, or one of its recorded episodes, to MP4 or GIF",
    )
    video.add_argument("run_dir", type=Path)
    video.add_argument(
        "--iteration",
        type=_nonneg_int,
        default=None,
        help="film this iteration's recorded bag (iterations count from 0, as the bags' "
        "names iterNNNN_trialNN)",
    )
    video.add_argument(
        "--trial",
        type=_nonneg_int,
        default=None,
        help="with --iteration: which trial, counting from 0 (default 0)",
    )
    video.add_argument(
        "--episode", type=Path, default=None, help="film this episode bag (a bag directory)"
    )
    video.add_argument(
        "--out",
        type=Path,
        default=None,
        help="file ending in .mp4 or .gif (default: RUN_DIR/mean_policy.mp4, or the bag's "
        "name .mp4 in RUN_DIR)",
    )
    video.add_argument("--fps", type=float, default=25.0, help="frames per second (25)")
    video.add_argument(
        "--speed",
        type=float,
        default=None,
        help="robot seconds per video second (default 1 for the cart-pole, 0.5 for the throw)",
    )

    live = sub.add_parser(
        "live", help="serve a running (or finished) run to Foxglove over WebSocket"
    )
    live.add_argument("run_dir", type=Path)
    live.add_argument("--host", default="127.0.0.1", help="interface to serve on (127.0.0.1)")
    live.add_argument("--port", type=_port, default=8765, help="WebSocket port (8765; 0: any)")
    live.add_argument(
        "--no-episodes", action="store_true", help="progress only: do not replay episodes"
    )
    live.add_argument(
        "--until-done", action="store_true", help="stop once the run has all its iterations"
    )
    live.add_argument(
        "--no-loop",
        action="store_true",
        help="replay each iteration's best episode once (default: the latest one again and "
        "again until the next, so a late viewer sees the robot move)",
    )

    plot = sub.add_parser("plot", help="plot the learning curve of a run directory")
    plot.add_argument("run_dir", type=Path)

    bench = sub.add_parser("bench", help="run benchmarks and print their figures")
    bench.add_argument(
        "what",
        nargs="?",
        default="all",
        help="core | sim | inprocess | tracker | ros | model | all",
    )

    estop = sub.add_parser(
        "estop", help="engage (or --release) the robot's emergency stop over ROS"
    )
    estop.add_argument("--release", action="store_true", help="release an engaged e-stop")
    estop.add_argument(
        "--domain-id",
        type=_domain_id,
        default=None,
        help="ROS_DOMAIN_ID of the run (default: the exported ROS_DOMAIN_ID, else 0)",
    )

    soak = sub.add_parser(
        "soak",
        help="a long cart-pole run over ROS: memory, descriptors, time per trial, lost messages",
    )
    soak.add_argument("--trials", type=_positive_int, default=1000, help="default: 1000")
    soak.add_argument(
        "--duration",
        type=_positive_float,
        default=0.5,
        help="s per trial (default 0.5; the paper: 2)",
    )
    soak.add_argument("--seed", type=_seed, default=0)
    soak.add_argument(
        "--interval", type=_positive_float, default=1.0, help="s between samples (> 0)"
    )
    soak.add_argument("--out", type=Path, default=Path("results/soak"), help="run directory")

    # its options are the episode player's: main() hands everything after 'replay' to it
    sub.add_parser(
        "replay", add_help=False, help="publish recorded episodes on their topics (replay -h)"
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    # progress reaches a file or a pipe line by line, as it does a terminal (Python
    # block-buffers stdout when it is not a terminal: `make run > log` showed nothing for
    # the whole run)
    for stream in (sys.stdout, sys.stderr):
        reconfigure = getattr(stream, "reconfigure", None)
        if reconfigure is not None:
            reconfigure(line_buffering=True)
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["replay"]:  # the episode player parses its own options, --help included
        from rpgpe_learner.ros import player

        return player.main(argv[1:], prog="rpgpe replay")
    args = build_parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except KeyboardInterrupt:
        print("rpgpe: interrupted; completed iterations are in the run directory", file=sys.stderr)
        return 130
    except (ValueError, FileNotFoundError, ImportError, FloatingPointError) as exc:
        print(f"rpgpe: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        import errno

        if exc.errno not in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
            raise
        # the disk filled while the summary or rho was written (atomically: the old one
        # stays): what was completed is kept, --resume continues once there is space
        print(f"rpgpe: error: {exc}; free space, then --resume the run", file=sys.stderr)
        return 1
    except Exception as exc:
        names = {c.__name__ for c in type(exc).__mro__}
        if "RenderingUnavailable" in names:  # no GL backend: what to install, one line
            print(f"rpgpe: error: {exc}", file=sys.stderr)
            return 2
        if not names & _RUN_FAILURES:
            raise
        # a node died or stopped, a bag could not be written: one line (the first, which
        # names the node and its log), exit 1; what was completed stays, --resume continues
        first = str(exc).splitlines()[0].rstrip(":") if str(exc) else type(exc).__name__
        print(f"rpgpe: error: {first}", file=sys.stderr)
        return 1


#: failures of a run (not of its arguments): reported in one line with exit code 1
_RUN_FAILURES = {
    "BringupError",
    "RosTransportError",
    "RecordingError",
    "EstopNotConfirmed",
    "TrialWorkersFailed",
    "IterationIncomplete",
}


if __name__ == "__main__":
    sys.exit(main())
