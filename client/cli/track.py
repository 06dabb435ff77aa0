"""``facecast track``: tracked points (C3D markers, MediaPipe, OpenFace) or video -> FAPs.

Examples::

    facecast track video take.mp4 --out take.fap --npz take.npz
    facecast track video --camera 0 --url ws://127.0.0.1:8765 --session live
    facecast track mediapipe take.npz --out take.fap
    facecast track openface take.csv --method linear --neutral 12 --out take.fap
    facecast track c3d take.c3d --map face_markers.json --out take.fap
    facecast track mediapipe take.npz --url ws://127.0.0.1:8765 --session demo

FAPs are chosen by the model fit under the server's semantics (``--semantics``, default the
shipped calibrated one; docs/TRACKING.md §10); ``--fit direct --semantics standard`` reads each
FAP off its own feature point as MPEG-4's one-axis semantics defines it (§5).

``--neutral N`` picks the neutral frame (0-based). Without it the frame with the most closed
mouth and, among those, the most open eyes is used (see ``client.tracking.pipeline``); a
track without lip or eyelid points falls back to its first fully tracked frame.

Output: ``--out FILE.fap`` writes integer FAPs with ``protocol.fapfile.writer.write_fap`` (``-`` for
stdout; the header's frame rate is an integer, so a rate such as 29.97 is written as 30, with a
note); ``--url`` streams the float FAPs live to a session at the capture's timing through
``client.source.SourceClient``. Progress and the tracking summary go to stderr.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from client.cli.outputs import refuse_overwriting_inputs
from client.cli.progress import StderrProgress
from client.errors import ClientError, TrackingError


def register(subparsers: Any) -> None:
    """Add the ``track`` command to the top-level subparsers."""
    parser = subparsers.add_parser(
        "track",
        help="turn tracked face points (C3D, MediaPipe, OpenFace) into FAPs",
        description="Estimate the head motion of every frame, undo it, and write the "
        "feature points' displacements from a neutral frame as MPEG-4 FAPs (plus head "
        "rotation FAPs 48-50).",
    )
    parser.add_argument(
        "kind", choices=("c3d", "mediapipe", "openface", "video"), help="input format"
    )
    parser.add_argument(
        "input", metavar="INPUT", nargs="?", help="the track or video file (not with --camera)"
    )
    parser.add_argument(
        "--camera", type=int, metavar="N", help="video: track camera N live instead of a file"
    )
    parser.add_argument(
        "--seconds", type=float, help="--camera: stop after this many seconds (default: Ctrl-C)"
    )
    parser.add_argument("--npz", metavar="OUT.npz", help="video: also keep the landmarks")
    parser.add_argument(
        "--semantics",
        metavar="NAME|FILE",
        help="the FAP semantics the FAPs are chosen under: calibrated (default, the server's "
        "default), standard, or a facecast-semantics/1 file",
    )
    parser.add_argument(
        "--fit",
        choices=("model", "direct"),
        default="model",
        help="model: FAPs whose deformation best matches every tracked point (default); "
        "direct: each FAP read off its own feature point (standard semantics only)",
    )
    parser.add_argument(
        "--smooth",
        type=float,
        default=0.0,
        metavar="SECONDS",
        help="causal smoothing time constant (default 0: none)",
    )
    parser.add_argument(
        "--neutral",
        type=int,
        metavar="N",
        help="0-based frame used as the neutral face (default: auto, most closed mouth "
        "and most open eyes)",
    )
    parser.add_argument(
        "--map",
        metavar="MAP",
        help="marker map JSON (required for c3d: {'markers': {LABEL: FP}, 'head': [...], "
        "'units': 'mm'}); for landmark trackers a TSV/JSON replacing the shipped FP map",
    )
    parser.add_argument(
        "--method",
        choices=("kabsch", "linear"),
        default="kabsch",
        help="head-motion estimator (default kabsch; linear = the paper's method)",
    )
    parser.add_argument(
        "--fps", type=float, help="frame rate to write/announce (default: the track's)"
    )
    parser.add_argument("--name", help="name in the .fap header (default: the input's stem)")
    out = parser.add_mutually_exclusive_group(required=True)
    out.add_argument("--out", metavar="FILE.fap", help="write a .fap file ('-' for stdout)")
    out.add_argument("--url", metavar="URL", help="stream live to a facecast server")
    parser.add_argument("--session", help="session id to animate (with --url)")
    parser.add_argument("--token", help="source token (with --url)")
    parser.set_defaults(func=track_command, command="track")


def _check_args(args: argparse.Namespace) -> None:
    if args.url is not None:
        from client.endpoints import check_url
        from client.sessions import fetch_sessions, session_of

        args.session = session_of(args.url, args.session, "") or None
        if not args.session:
            raise TrackingError(
                "--url needs --session SESSION (or the URL's ?session=): the session to animate"
            )
        check_url(args.url)  # before the tracking, which can take a while
        fetch_sessions(args.url, args.token)  # a server that is not there says so now, too
    if args.fps is not None and not args.fps > 0:
        raise TrackingError(f"--fps {args.fps} must be a positive frame rate")
    if args.camera is not None and (args.kind != "video" or args.input is not None):
        raise TrackingError("--camera N is for `facecast track video` without an input file")
    if args.camera is None and args.input is None:
        raise TrackingError(f"`facecast track {args.kind}` needs the INPUT file")
    if args.kind != "video" and args.npz is not None:
        raise TrackingError("--npz keeps the landmarks of `facecast track video`")
    outputs = {"the input file": args.input, "the --map file": args.map}
    refuse_overwriting_inputs(args.out, outputs, "--out")
    refuse_overwriting_inputs(args.npz, outputs, "--npz")


def _read(args: argparse.Namespace) -> Any:
    """The :class:`~client.tracking.sources.Track` of the input (a video is tracked first)."""
    from client.tracking.sources import read_track

    if args.kind != "video":
        return read_track(args.kind, args.input, args.map)
    from client.tracking.video import track_video

    line = StderrProgress()
    landmarks = track_video(
        args.input, progress=lambda done, total: line.count("face mesh", done, total, "frames")
    )
    line.end()
    print(
        f"video {args.input}: {len(landmarks.landmarks)} frames, {landmarks.faces} with a face, "
        f"{landmarks.fps:g} fps",
        file=sys.stderr,
    )
    if args.npz is not None:
        landmarks.save(args.npz)
        print(f"wrote the landmarks to {args.npz}", file=sys.stderr)
    return landmarks.track()


def track_command(args: argparse.Namespace) -> int:
    from client.tracking.pipeline import rounded, track_faps

    _check_args(args)
    if args.camera is not None:
        from client.cli.camera import camera_command

        return camera_command(args)
    track = _read(args)
    status = StderrProgress()
    result = track_faps(
        track,
        neutral=args.neutral,
        method=args.method,
        progress=lambda done, total: status.count("tracking", done, total, "frames"),
        semantics=args.semantics,
        fit=args.fit,
        smoothing=args.smooth,
    )
    status.end()
    for line in result.summary.lines():
        print(line, file=sys.stderr)
    fps = float(args.fps or track.fps)
    if args.out is not None:
        from protocol.fapfile.quirks import FapWarning
        from protocol.fapfile.writer import write_fap

        name = args.name or Path(args.input).stem
        notes: list[FapWarning] = []
        text = write_fap(rounded(result.frames), fps, name, notes=notes)
        for note in notes:
            print(f"note: {note.message}", file=sys.stderr)
        if args.out == "-":
            sys.stdout.write(text)
        else:
            Path(args.out).write_text(text, encoding="utf-8", newline="\n")
            print(f"wrote {len(result.frames)} frames to {args.out}", file=sys.stderr)
        return 0
    import asyncio

    sent = asyncio.run(_stream(result.frames, args.url, args.session, args.token, fps))
    print(f"sent {sent} of {len(result.frames)} frames to {args.url}", file=sys.stderr)
    return 0


async def _stream(frames: list[Any], url: str, session: str, token: str | None, fps: float) -> int:
    """Send frames at their capture timing; returns how many the connection took."""
    import asyncio
    import time

    try:
        from client.source import SourceClient
    except ImportError as exc:  # the live client is an optional part of the install
        raise ClientError(f"live streaming is not available in this install ({exc})") from None
    from protocol.frame import FapFrame
    from protocol.limits import MAX_FPS

    sent = 0
    announce = min(fps, MAX_FPS)
    async with SourceClient(url, session, token, fps=announce) as source:
        start = time.monotonic()
        t0 = (frames[0].timestamp or 0.0) if frames else 0.0
        for i, frame in enumerate(frames):
            at = (frame.timestamp - t0) if frame.timestamp is not None else i / fps
            delay = start + at - time.monotonic()
            if delay > 0:
                await asyncio.sleep(delay)
            # Capture times are relative to the take; the source stamps the send time instead,
            # which is what a viewer's latency figure needs.
            live = FapFrame(frame.values, frame.mask, number=frame.number)
            if await source.send(live):
                sent += 1
    return sent
