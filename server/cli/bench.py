"""``facecast bench …``: reproducible benchmarks with JSON output.

Each benchmark lives in its own module exposing ``register_bench(subparsers)`` (which sets
``func`` to a handler returning an exit code) and ``run(args) -> dict``. ``bench all`` runs every
one in this process, side by side, and collates their JSON under one object.
"""

from __future__ import annotations

import argparse
import importlib
import json
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from server.cli.paths import check_output
from server.errors import BenchError

BENCH_MODULES: tuple[tuple[str, str], ...] = (
    ("deform", "server.bench.deform"),
    ("codec", "server.bench.codec"),
    ("messages", "server.bench.messages"),
    ("fidelity", "server.bench.fidelity.bench"),
    ("capture", "server.bench.capture.bench"),
    ("fanout", "server.bench.fanout.bench"),
    ("upload", "server.bench.upload.bench"),
    ("fdp-auto", "server.bench.fdp_auto.bench"),
    ("own-face", "server.bench.own_face.bench"),
)


def _available() -> list[tuple[str, Any]]:
    return [(name, importlib.import_module(module)) for name, module in BENCH_MODULES]


def machine_info() -> dict[str, Any]:
    """What a reader needs to weigh the figures: the machine and library versions."""
    import os

    import numpy as np

    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "platform": platform.platform(),
        "when": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def write_report(report: dict[str, Any], out: str | None) -> None:
    """Print the JSON report to stdout, and to ``out`` when given.

    stdout first: should the file fail after all (disk full), the run's figures are not lost.
    """
    text = json.dumps(report, indent=2, sort_keys=False)
    print(text, flush=True)
    if out:
        Path(out).write_text(text + "\n", encoding="utf-8")
        print(f"wrote {out}", file=sys.stderr)


OUTPUT_OPTIONS = (("json", "--json"), ("plot", "--plot"))
"""The files a benchmark may write: checked before it runs (a typo must not cost a run)."""


def check_outputs(args: argparse.Namespace) -> None:
    """Raise BenchError when ``--json``/``--plot`` could not be written (checked up front)."""
    for attr, option in OUTPUT_OPTIONS:
        out = getattr(args, attr, None)
        if out:
            check_output(option, out, (), BenchError)


def _checked(handler: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    def run_checked(args: argparse.Namespace) -> int:
        check_outputs(args)  # cli.main turns the BenchError into one line, status 1
        return handler(args)

    return run_checked


def _run_all(args: argparse.Namespace) -> int:
    report: dict[str, Any] = {"machine": machine_info(), "benchmarks": {}}
    parser = argparse.ArgumentParser(prog="facecast bench")
    sub = parser.add_subparsers(dest="bench")
    modules = _available()
    for _, module in modules:
        module.register_bench(sub)
    for name, module in modules:
        if name in args.skip:
            continue
        if args.only and name not in args.only:
            continue
        argv = [name, *(["--quick"] if args.quick else [])]
        if name in ("fidelity", "capture"):
            if not args.track:
                report["benchmarks"][name] = {"skipped": "no --track FILE.npz given"}
                print(f"== bench {name} skipped: it needs --track FILE.npz", file=sys.stderr)
                continue
            argv += ["--track", args.track]
        sub_args = parser.parse_args(argv)
        print(f"== bench {name}", file=sys.stderr)
        started = time.perf_counter()
        result = module.run(sub_args)
        result["elapsed_s"] = round(time.perf_counter() - started, 2)
        report["benchmarks"][name] = result
    write_report(report, args.json)
    return 0


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    bench = subparsers.add_parser("bench", help="run benchmarks (JSON on stdout)")
    sub = bench.add_subparsers(dest="bench", metavar="BENCH")
    names = [name for name, _ in BENCH_MODULES]
    for _, module in _available():
        module.register_bench(sub)
    every = sub.add_parser("all", help="run every benchmark side by side and collate the JSON")
    every.add_argument("--json", metavar="OUT", help="also write the report to OUT")
    every.add_argument("--quick", action="store_true", help="CI-sized runs")
    every.add_argument(
        "--track", metavar="FILE.npz", help="MediaPipe track for bench fidelity (else skipped)"
    )
    every.add_argument(
        "--skip", action="append", default=[], choices=names, help="skip a benchmark by name"
    )
    every.add_argument(
        "--only", action="append", default=[], choices=names, help="run only these benchmarks"
    )
    every.set_defaults(func=_run_all)
    for parser in sub.choices.values():
        parser.set_defaults(func=_checked(parser.get_default("func")))

    def _usage(_args: argparse.Namespace) -> int:
        bench.print_help()
        return 2

    bench.set_defaults(func=_usage)
