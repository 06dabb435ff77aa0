"""``facecast replay``, ``facecast view`` and ``facecast loadtest``.

Heavy imports (websockets, psutil, matplotlib, pyglet) happen inside the handlers, so the CLI
starts fast.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
from pathlib import Path
from typing import Any, TypeAlias

from protocol.fapfile.options import add_reader_flags

DEFAULT_URL = "ws://127.0.0.1:8765"


Subparsers: TypeAlias = "argparse._SubParsersAction[argparse.ArgumentParser]"


def register(subparsers: Subparsers) -> None:
    """Add the client commands to the ``facecast`` CLI."""
    _add_replay(subparsers)
    _add_view(subparsers)
    _add_loadtest(subparsers)


def _add_replay(subparsers: Subparsers) -> None:
    replay = subparsers.add_parser(
        "replay",
        help="stream a .fap file to a session at its own frame rate",
        description="Stream a .fap file to a session, paced on absolute monotonic deadlines "
        "(no cumulative drift). Prints progress on stderr and the achieved fps and drift at "
        "the end.",
    )
    replay.add_argument("file", type=Path, help="the .fap file")
    replay.add_argument("--url", default=DEFAULT_URL, help="server URL (default %(default)s)")
    replay.add_argument(
        "--session", default=None, help="session id (default: the URL's ?session=, else replay)"
    )
    replay.add_argument("--token", default=None, help="source token, if the server needs one")
    replay.add_argument("--loop", action="store_true", help="start over at the end")
    replay.add_argument("--speed", type=float, default=1.0, help="playback speed factor")
    replay.add_argument("--frames", type=int, default=None, help="stop after N frames")
    replay.add_argument(
        "--dry-run",
        action="store_true",
        help="pace the frames without a server (measures pacing drift only)",
    )
    replay.add_argument("--json", type=Path, default=None, help="write the result as JSON")
    add_reader_flags(replay)
    replay.set_defaults(func=_replay)


def _add_view(subparsers: Subparsers) -> None:
    view = subparsers.add_parser(
        "view",
        help="watch a session in a window (or headless snapshots)",
        description="Watch a session: a pyglet window with fps and latency, or --headless "
        "to receive frames and save a PNG rendered by the built-in software rasteriser.",
    )
    view.add_argument("--url", default=DEFAULT_URL, help="server URL (default %(default)s)")
    view.add_argument(
        "--session", default=None, help="session id (default: the URL's ?session=, else demo)"
    )
    view.add_argument(
        "--mesh", default=None, help="mesh id (default: the URL's ?mesh=, else the session's)"
    )
    view.add_argument("--codec", default="q16z", choices=("f32", "q16", "q16z"))
    view.add_argument(
        "--compact",
        action="store_true",
        help="compact mode: receive the deformation operator once and FAP frames, and deform "
        "them here (instead of receiving vertex deltas; --codec is then unused)",
    )
    view.add_argument("--token", default=None, help="viewer token, if the server needs one")
    view.add_argument("--headless", action="store_true", help="no window: receive and render")
    view.add_argument(
        "--frames", type=int, default=None, help="stop after N frames (headless default 1)"
    )
    view.add_argument("--seconds", type=float, default=0.0, help="window: close after S seconds")
    view.add_argument(
        "--snapshot",
        type=Path,
        default=None,
        help="save the last frame as PNG to this file (missing folders are created)",
    )
    view.add_argument("--size", type=int, default=512, help="image size in pixels")
    view.add_argument(
        "--wait", type=float, default=30.0, help="headless: seconds to wait for the frames"
    )
    view.add_argument("--overlay", action="store_true", help="headless: draw fps/latency text")
    view.set_defaults(func=_view)


def _add_loadtest(subparsers: Subparsers) -> None:
    load = subparsers.add_parser(
        "loadtest",
        help="many viewers over several processes: fps and latency against viewer count",
        description="Load-test a server on this machine (loopback only). Without --url, "
        "starts 'facecast serve --port 0' itself. A step is held at 30 fps when the median "
        "delivered fps >= 29.5, p99 latency <= --max-p99-ms and >= 99% of viewers still "
        "connected and receiving at the end of the window. With --ramp, the result is the "
        "largest N such that every step up to N was held.",
    )
    load.add_argument(
        "--url",
        action="append",
        default=None,
        help="server URL (loopback); repeat for the nodes of one cluster, tested at once",
    )
    load.add_argument(
        "--session", default=None, help="session id (default: the URL's ?session=, else demo)"
    )
    counts = load.add_mutually_exclusive_group()
    counts.add_argument(
        "--viewers", type=int, default=100, help="viewers of the one step (default %(default)s)"
    )
    load.add_argument(
        "--sources",
        type=int,
        default=None,
        help="synthetic 30 fps sources (default 0 for demo, else 1; M > 1 drives sessions "
        "S, S.2 … S.M)",
    )
    load.add_argument("--seconds", type=float, default=10.0, help="measuring seconds per step")
    load.add_argument("--codec", default="q16z", choices=("f32", "q16", "q16z"))
    load.add_argument(
        "--compact",
        action="store_true",
        help="compact viewers (operator once, then relayed FAP frames; the load viewers count "
        "frames without deforming them)",
    )
    counts.add_argument(
        "--ramp",
        default=None,
        help="one step per viewer count, strictly ascending, e.g. 100,500,1000,1500; stops "
        "after two steps in a row not held",
    )
    load.add_argument("--processes", type=int, default=None, help="worker processes")
    load.add_argument("--max-p99-ms", type=float, default=100.0, help="p99 latency bound (ms)")
    load.add_argument(
        "--source-token",
        "--token",
        dest="token",
        default=None,
        help="source token for the synthetic sources (--token is the same option)",
    )
    load.add_argument(
        "--viewer-token",
        default=None,
        metavar="TOKEN",
        help="viewer token every load viewer sends, if the server needs one "
        "(facecast serve --viewer-token)",
    )
    load.add_argument("--json", type=Path, default=None, help="write the report as JSON")
    load.add_argument("--plot", type=Path, default=None, help="write a PNG plot")
    load.set_defaults(func=_loadtest)


def _check_replay_args(args: argparse.Namespace) -> None:
    """Refuse a bad ``facecast replay`` option before the file is read or a server reached."""
    from client.cli.outputs import refuse_overwriting_inputs
    from client.endpoints import check_url
    from client.errors import ClientError
    from client.replay import MAX_SPEED, MIN_SPEED
    from client.sessions import session_of

    if not args.dry_run:
        check_url(args.url)
    args.session = session_of(args.url, args.session, "replay")

    if not (math.isfinite(args.speed) and args.speed > 0):
        raise ClientError(f"--speed must be a positive number, got {args.speed}")
    if not MIN_SPEED <= args.speed <= MAX_SPEED:
        raise ClientError(
            f"--speed must be in {MIN_SPEED:g}..{MAX_SPEED:g} (1 = the file's own rate), "
            f"got {args.speed:g}"
        )
    if args.frames is not None and args.frames < 1:
        raise ClientError(f"--frames must be >= 1, got {args.frames}")
    refuse_overwriting_inputs(args.json, {"the .fap file being replayed": args.file}, "--json")


def _replay(args: argparse.Namespace) -> int:
    from client.errors import ClientError
    from client.replay import load_fap
    from protocol.fapfile.options import reader_options
    from protocol.fapfile.quirks import LAYOUT_ONLY
    from protocol.limits import MAX_FPS

    _check_replay_args(args)
    fap = load_fap(args.file, **reader_options(args))
    for warning in fap.warnings:
        if warning.code not in LAYOUT_ONLY:  # fap info lists those; they change no frame
            print(f"warning: {warning}", file=sys.stderr)
    rate = fap.fps * args.speed
    if rate > MAX_FPS and not args.dry_run:
        raise ClientError(
            f"{fap.fps:g} fps × speed {args.speed:g} = {rate:g} fps is above the protocol's "
            f"{MAX_FPS:g} fps limit; lower --speed (or use --dry-run to measure pacing)"
        )
    print(
        f"{args.file}: {len(fap.frames)} frames at {fap.fps:g} fps; sending at {rate:g} fps "
        f"to {args.url} session {args.session!r}{' (dry run)' if args.dry_run else ''}",
        file=sys.stderr,
    )
    result = asyncio.run(_stream(args, fap, rate))
    stats = result.pacing
    print(
        f"done: {result.frames} frames in {stats.elapsed:.2f} s, achieved {stats.achieved_fps:.3f} "
        f"fps (target {stats.target_fps:g}), drift {stats.drift * 1e3:+.3f} ms "
        f"(mean lateness {stats.mean_late * 1e3:.3f} ms, max {stats.max_late * 1e3:.3f} ms, "
        f"{stats.resyncs} resyncs), sent {result.sent}, dropped {result.dropped}, "
        f"reconnects {result.reconnects}",
        file=sys.stderr,
    )
    if args.json is not None:
        args.json.write_text(json.dumps(result.as_dict(), indent=2) + "\n", encoding="utf-8")
    return 0


async def _stream(args: argparse.Namespace, fap: Any, rate: float) -> Any:
    """Replay ``fap`` at ``rate`` fps (to nobody in a dry run), printing progress."""
    from client.cli.progress import StderrProgress
    from client.replay import ReplayProgress, replay

    line = StderrProgress()

    def progress(p: ReplayProgress) -> None:
        extra = f", {p.dropped} dropped, {p.reconnects} reconnects" if p.dropped else ""
        line.update(
            f"  {p.frames} frames sent, {p.achieved_fps:.2f} fps (target {p.target_fps:g})"
            f"{f', loop {p.loops + 1}' if args.loop else ''}{extra}",
            stage="replay",
        )

    options = {"speed": args.speed, "loop": args.loop, "max_frames": args.frames}
    try:
        if args.dry_run:
            return await replay(fap.frames, fap.fps, None, progress=progress, **options)
        return await _stream_to_server(args, fap, rate, progress, options)
    finally:
        line.end()


async def _stream_to_server(
    args: argparse.Namespace, fap: Any, rate: float, progress: Any, options: dict[str, Any]
) -> Any:
    """Replay ``fap`` to the server at ``rate`` fps (``options``: speed, loop, max_frames)."""
    from client.errors import ClientError
    from client.replay import replay
    from client.source import SourceClient

    async with SourceClient(args.url, args.session, args.token, fps=rate) as source:
        accepted = source.welcome.max_fps if source.welcome is not None else rate
        if accepted < rate:
            # the server drops what exceeds its budget, so the replay would claim every
            # frame sent while viewers and recordings miss some
            raise ClientError(
                f"the server accepts at most {accepted:g} fps on session {args.session!r}; "
                f"sending {rate:g} fps would lose frames there: use --speed "
                f"{accepted / fap.fps:.3g} or lower"
            )
        return await replay(fap.frames, fap.fps, source, progress=progress, **options)


def _view(args: argparse.Namespace) -> int:
    from client.cli.progress import StderrProgress
    from client.endpoints import check_url
    from client.errors import ClientError
    from client.sessions import check_session_exists, session_of, url_query_value
    from client.view.headless import MAX_HEADLESS_FRAMES, MAX_WAIT_SECONDS, run_headless
    from client.view.render import check_image_size
    from client.view.window import run_window

    # Checked before connecting: the image size was otherwise refused only once the frames
    # had arrived, after the whole wait.
    check_url(args.url)
    args.session = session_of(args.url, args.session, "demo")
    args.mesh = args.mesh or url_query_value(args.url, "mesh")
    check_image_size(args.size)
    if not (math.isfinite(args.wait) and 0 <= args.wait <= MAX_WAIT_SECONDS):
        raise ClientError(f"--wait must be 0..{MAX_WAIT_SECONDS:g} seconds, got {args.wait:g}")
    if not (math.isfinite(args.seconds) and args.seconds >= 0):
        raise ClientError(f"--seconds must be >= 0 (0 = until closed), got {args.seconds:g}")
    if args.frames is not None and not 0 <= args.frames <= MAX_HEADLESS_FRAMES:
        raise ClientError(f"--frames must be in 0..{MAX_HEADLESS_FRAMES}, got {args.frames}")
    # The PNG is written only after every frame arrived: a path that cannot be written must
    # fail now, not after the whole --wait.
    if args.snapshot is not None:
        check_snapshot(args.snapshot)
    # Asked before connecting: a viewer's connection would create the session, and a headless
    # view would learn that nobody streams to it only after the whole --wait.
    entry = check_session_exists(args.url, args.session, args.token)
    if entry is not None and not entry.get("source_present") and (args.frames or args.headless):
        print(
            f"session {args.session!r} has no source yet; waiting for one"
            + (f" (up to {args.wait:g} s)" if args.headless else ""),
            file=sys.stderr,
        )
    waiting = StderrProgress()
    try:
        if args.headless:
            frames = 1 if args.frames is None else args.frames
            result = asyncio.run(
                run_headless(
                    args.url,
                    args.session,
                    mesh=args.mesh,
                    codec=args.codec,
                    token=args.token,
                    frames=frames,
                    snapshot=args.snapshot,
                    size=args.size,
                    wait=args.wait,
                    overlay=args.overlay,
                    compact=args.compact,
                    progress=lambda text: waiting.update(text, stage="view"),
                )
            )
        else:
            result = run_window(
                args.url,
                args.session,
                mesh=args.mesh,
                codec=args.codec,
                token=args.token,
                size=args.size,
                frames=args.frames or 0,
                snapshot=args.snapshot,
                seconds=args.seconds,
                compact=args.compact,
            )
    except OSError as exc:
        # The check above cannot see everything (a full disk, the folder changed meanwhile):
        # a failed write of the snapshot still names the option, in one line.
        if args.snapshot is None or not _about_path(exc, args.snapshot):
            raise
        raise ClientError(
            f"--snapshot {args.snapshot}: cannot write ({exc.strerror or exc})"
        ) from exc
    waiting.end()
    print(result.summary(), file=sys.stderr)
    if result.snapshot:
        print(f"snapshot: {result.snapshot}", file=sys.stderr)
    return 0


def check_snapshot(path: Path) -> None:
    """Refuse a ``--snapshot`` path the PNG could not be written to, before any connection.

    The file may exist (it is replaced); missing folders are created by the write, so the
    nearest existing folder above it must be a folder this user may write in.

    Raises:
        ClientError: ``"--snapshot PATH: <what is wrong>; <what to give instead>"``.
    """
    import os

    from client.errors import ClientError

    where = f"--snapshot {path}"
    if path.is_dir():
        raise ClientError(f"{where}: is a folder; give a file name such as {path / 'view.png'}")
    if path.exists() and not os.access(path, os.W_OK):
        raise ClientError(f"{where}: the file exists and is not writable")
    # The nearest ancestor that exists: the write creates the rest below it.
    parent = path.absolute().parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise ClientError(
            f"{where}: {parent} is a file, not a folder; the snapshot cannot be written under it"
        )
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ClientError(f"{where}: the folder {parent} is not writable")


def _about_path(exc: OSError, path: Path) -> bool:
    """Whether ``exc`` is about ``path`` or a folder above it (a failed write or mkdir)."""
    named = {str(name) for name in (exc.filename, exc.filename2) if name is not None}
    spellings = {path, path.absolute(), *path.parents, *path.absolute().parents}
    return bool(named & {str(p) for p in spellings})


def _loadtest(args: argparse.Namespace) -> int:
    import os

    from client.cli.outputs import refuse_overwriting_inputs
    from client.errors import ClientError
    from client.load.config import LoadtestConfig
    from client.load.report import plot_path, write_json, write_plot
    from client.load.runner import run_loadtest
    from client.sessions import session_of

    urls = args.url or [None]
    session = args.session
    for url in args.url or []:  # the nodes of one cluster serve one session
        session = session_of(url, session, "") or None
    session = session or "demo"
    if args.ramp is not None:
        try:
            steps = tuple(int(x) for x in args.ramp.split(",") if x.strip())
        except ValueError:
            steps = ()
        if not steps:
            raise ClientError(
                f"--ramp must be comma-separated viewer counts such as 100,500,1000; "
                f"got {args.ramp!r}"
            )
    else:
        steps = (args.viewers,)
    # 0 is not "the default": it is refused by LoadtestConfig like any other bad count.
    processes = args.processes if args.processes is not None else max(2, os.cpu_count() or 2)
    if args.plot is not None:
        refuse_overwriting_inputs(plot_path(args.plot), {"the --json file": args.json}, "--plot")
    progress = LoadProgress()
    # Several --url: nodes of one cluster (facecast serve --redis), measured at the same time;
    # the synthetic sources connect to the first, so the others' viewers get frames via Redis.
    cfg = LoadtestConfig(
        url=urls[0],
        extra_urls=tuple(urls[1:]),
        session=session,
        steps=steps,
        sources=args.sources,
        seconds=args.seconds,
        codec=args.codec,
        compact=args.compact,
        processes=processes,
        max_p99_ms=args.max_p99_ms,
        token=args.token,
        viewer_token=args.viewer_token,
    )
    report = asyncio.run(run_loadtest(cfg, progress))
    held = report["max_viewers_held"]
    held_any = report.get("max_viewers_held_any")
    failures = []
    for s in report["steps"]:
        n, ended = s["viewers"], s.get("ended_early", 0)
        never = s.get("failed", n - s["connected"])
        if never:
            failures.append(f"{never} of {n} viewers failed to connect")
        if ended:
            failures.append(
                f"{ended} of {n} viewers ended early ({s['dropped_connections']} closed, "
                f"{s['stalled']} stalled)"
            )
    failed = f" ({'; '.join(failures)})" if failures else ""
    # A step held after a miss is noise or luck, not capacity: said, but not the headline.
    after_miss = (
        f"; {held_any} also held, after a step that was not" if held_any not in (None, held) else ""
    )
    print(
        f"{', '.join(report['config']['urls'])}: most viewers held at 30 fps: "
        f"{held if held else 'none'}{after_miss}{failed}",
        file=sys.stderr,
    )
    if args.json is not None:
        write_json(report, args.json)
        print(f"wrote {args.json}", file=sys.stderr)
    if args.plot is not None:
        print(f"wrote {write_plot(report, args.plot)}", file=sys.stderr)
    return 0


class LoadProgress:
    """The load test's progress on stderr: each event a line, and the once-a-second status of
    a step through :class:`client.cli.progress.StderrProgress` (redrawn on a terminal, a line
    every few seconds in a log)."""

    def __init__(self) -> None:
        from client.cli.progress import StderrProgress

        self.line = StderrProgress()

    def __call__(self, text: str) -> None:
        self.line.end()
        print(text, file=sys.stderr, flush=True)

    def status(self, text: str, stage: str) -> None:
        self.line.update(text, stage=stage)
