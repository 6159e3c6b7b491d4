"""The ``rpgpe`` command line: learn, bench (more subcommands arrive with the runner)."""

from __future__ import annotations

import argparse
import sys


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rpgpe", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    bench = sub.add_parser("bench", help="run a benchmark and print its figures")
    bench.add_argument("what", choices=["core", "all"], help="which benchmark")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "bench":
        from rpgpe_learner import bench as bench_mod

        return bench_mod.main(args.what)
    return 2


if __name__ == "__main__":
    sys.exit(main())
