"""``facecast bench codec``: bytes per frame and encode/decode cost of every delta codec.

The deltas are animation: the demo face deformed by every frame of the ``.fap`` files in
``--fap-dir`` (any folder of them, e.g. other players' output), or by the built-in demo
animation (12 s at 30 fps: speech, brows, head turn, blinks, smile) without one;
``--synthetic`` takes smooth synthetic deltas on a grid instead. Codecs measured side by side,
on the same frames:

* ``f32``, ``q16``, ``q16z`` (protocol v1: zlib-wrapped deflate, level 1, of the q16 bytes
  in byte planes — every low byte, then every high byte);
* for the choice of q16z's layout and compressor: deflate of the plain q16 order at levels
  1/6/9, and zstd at levels 1/3 with and without byte planes (zstandard, server-side only —
  protocol/ may not import it and browsers have no native zstd).

Reported per codec: payload bytes per frame (mean, p50, p95, max), the whole ``delta`` message
size, encode and decode µs per frame (median over repeats), and for the quantised codecs the
max error against the 1e-4 × bbox-diagonal budget. Timing uses the best of ``--repeat`` passes
over all frames; read the ratios, the machine is shared.
"""

from __future__ import annotations

import argparse
import sys
import time
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from protocol.fapfile.options import add_reader_flags, reader_options
from protocol.frame import FapFrame
from server.errors import BenchError

GOAL_BYTES = 2048


def register_bench(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "codec", help="delta codecs: bytes per frame, encode/decode µs, error (JSON)"
    )
    parser.add_argument(
        "--fap-dir",
        type=Path,
        default=None,
        help="folder searched recursively for .fap files (default: the built-in demo animation)",
    )
    parser.add_argument("--max-frames", type=int, default=2000, help="frames used at most")
    parser.add_argument("--repeat", type=int, default=5, help="timing passes (best is kept)")
    parser.add_argument(
        "--synthetic",
        action="store_true",
        help="use synthetic smooth deltas on a 1,257-vertex grid instead of the demo face",
    )
    parser.add_argument("--quick", action="store_true", help="CI-sized run")
    parser.add_argument("--json", metavar="OUT", help="also write the report to OUT")
    add_reader_flags(parser.add_argument_group("reading the --fap-dir files"))
    parser.set_defaults(func=_handler)


def _handler(args: argparse.Namespace) -> int:
    from server.cli.bench import write_report
    from server.cli.paths import check_output

    if args.json:
        given = args.fap_dir
        fap_files = (
            [] if args.synthetic or given is None or not given.is_dir() else given.rglob("*.fap")
        )
        check_output("--json", args.json, (("a .fap input", f) for f in fap_files), BenchError)
    write_report(run(args), args.json)
    return 0


# --- inputs --------------------------------------------------------------------------------
def _fap_frames(
    fap_dir: Path, reading: dict[str, bool] | None = None
) -> tuple[list[FapFrame], dict[str, int], dict[str, str]]:
    """Every frame of the ``.fap`` files under ``fap_dir``, the frames per file used, and the
    files skipped with why."""
    from protocol.errors import ProtocolError
    from protocol.fapfile.reader import read_fap

    files = sorted(fap_dir.rglob("*.fap")) if fap_dir.is_dir() else []
    if not files:
        raise BenchError(
            f"no .fap files under {fap_dir}: pass another --fap-dir, leave it out for the "
            "built-in demo animation, or --synthetic to run without a face"
        )
    frames: list[FapFrame] = []
    used: dict[str, int] = {}
    skipped: dict[str, str] = {}
    for path in files:
        try:
            fap = read_fap(path.read_bytes(), source=str(path), **(reading or {}))
        except ProtocolError as exc:
            skipped[path.name] = str(exc)
            continue
        used[path.name] = len(fap.frames)
        frames.extend(fap.frames)
    return frames, used, skipped


def _demo_frames() -> list[FapFrame]:
    """One loop of the built-in demo animation (what ``facecast serve`` streams), 30 fps."""
    from server.hub.demo_source import PERIOD, DemoAnimation

    animation = DemoAnimation(30.0)
    return [animation.frame(n) for n in range(round(PERIOD * 30.0))]


def _real_deltas(
    fap_dir: Path | None, max_frames: int, reading: dict[str, bool] | None = None
) -> tuple[NDArray[np.float32], float, dict[str, Any]]:
    from server.core.face import Face

    face = Face.demo()
    skipped: dict[str, str] = {}
    if fap_dir is None:
        frames = _demo_frames()
        used = {"demo animation": len(frames)}
    else:
        frames, used, skipped = _fap_frames(fap_dir, reading)
    frames = frames[:max_frames]
    out = np.empty((len(frames), face.vertex_count, 3), dtype=np.float32)
    for i, frame in enumerate(frames):
        face.deform_into(frame, out[i])
    info = {
        "source": "demo face driven by "
        + ("the built-in demo animation" if fap_dir is None else ".fap files"),
        "fap_dir": None if fap_dir is None else str(fap_dir),
        "files": used,
        "skipped": skipped,
        "vertices": face.vertex_count,
        "bbox_diagonal": face.bbox_diagonal,
        "frames": len(frames),
        "moving_vertices_mean": float(np.mean(np.any(np.abs(out) > 0, axis=2).sum(axis=1))),
        "max_abs_delta": float(np.abs(out).max()) if len(frames) else 0.0,
    }
    return out, face.bbox_diagonal, info


def _synthetic_deltas(frames: int) -> tuple[NDArray[np.float32], float, dict[str, Any]]:
    # a smooth bump travelling over a 1,257-vertex sheet: a third of the vertices move
    side = np.linspace(-0.1, 0.1, 1257)
    x, y = side, np.sin(side * 40) * 0.05
    diag = float(np.hypot(np.ptp(x), np.ptp(y)))
    t = np.arange(frames)[:, None]
    bump = np.exp(-(((x[None, :] - 0.1 * np.sin(t / 10)) / 0.02) ** 2))
    bump[bump < 1e-3] = 0.0
    deltas = np.stack([bump * 0.004, bump * -0.008, bump * 0.002], axis=2).astype(np.float32)
    return deltas, diag, {"source": "synthetic", "vertices": 1257, "frames": frames}


# --- candidates ----------------------------------------------------------------------------
def _planes(q16: bytes) -> bytes:
    """Low bytes of every int16 code, then the high bytes (mostly 0x00/0xff for small codes)."""
    b = np.frombuffer(q16, dtype=np.uint8)
    return b[0::2].tobytes() + b[1::2].tobytes()


def _unplanes(data: bytes) -> bytes:
    b = np.frombuffer(data, dtype=np.uint8)
    half = b.size // 2
    out = np.empty(b.size, dtype=np.uint8)
    out[0::2], out[1::2] = b[:half], b[half:]
    return out.tobytes()


Candidate = tuple[Callable[[NDArray[np.float32]], bytes], Callable[[bytes], Any], bool]


def _candidates(vertices: int, step: float) -> dict[str, Candidate]:
    from protocol.codecs import DeltaEncoder, decode_deltas
    from protocol.messages import Codec

    f32 = DeltaEncoder(Codec.F32, vertices, step)
    q16 = DeltaEncoder(Codec.Q16, vertices, step)
    q16z = DeltaEncoder(Codec.Q16Z, vertices, step)

    def q16_then(compress: Callable[[bytes], bytes]) -> Callable[[NDArray[np.float32]], bytes]:
        return lambda d: compress(q16.encode(d))

    def decode_q16(raw: bytes) -> Any:
        return decode_deltas(Codec.Q16, raw, vertices, step)

    found: dict[str, Candidate] = {
        "f32": (f32.encode, lambda p: decode_deltas(Codec.F32, p, vertices, step), True),
        "q16": (q16.encode, decode_q16, True),
        "q16z (v1: deflate-1, zlib-wrapped)": (
            q16z.encode,
            lambda p: decode_deltas(Codec.Q16Z, p, vertices, step),
            True,
        ),
        "q16 + deflate-6": (
            q16_then(lambda b: zlib.compress(b, 6)),
            lambda p: decode_q16(zlib.decompress(p)),
            False,
        ),
        "q16 + deflate-9": (
            q16_then(lambda b: zlib.compress(b, 9)),
            lambda p: decode_q16(zlib.decompress(p)),
            False,
        ),
        "q16 (no planes) + deflate-1": (
            q16_then(lambda b: zlib.compress(b, 1)),
            lambda p: decode_q16(zlib.decompress(p)),
            False,
        ),
    }
    try:
        import zstandard
    except ImportError:
        return found
    dctx = zstandard.ZstdDecompressor()

    def unzstd(payload: bytes) -> bytes:
        raw: bytes = dctx.decompress(payload, max_output_size=6 * vertices)
        return raw

    for level in (1, 3):
        cctx = zstandard.ZstdCompressor(level=level)
        found[f"q16 + zstd-{level}"] = (
            q16_then(cctx.compress),
            lambda p: decode_q16(unzstd(p)),
            False,
        )
    cctx1 = zstandard.ZstdCompressor(level=1)
    found["q16 byte-planes + zstd-1"] = (
        q16_then(lambda b: cctx1.compress(_planes(b))),
        lambda p: decode_q16(_unplanes(unzstd(p))),
        False,
    )
    return found


def _time_per_frame(fn: Callable[[Any], Any], inputs: list[Any], repeat: int) -> float:
    """Best-of-``repeat`` mean µs per call over all inputs."""
    best = float("inf")
    for _ in range(repeat):
        started = time.perf_counter_ns()
        for item in inputs:
            fn(item)
        best = min(best, (time.perf_counter_ns() - started) / len(inputs) / 1000.0)
    return best


def check_args(args: argparse.Namespace) -> None:
    """Raise :class:`~server.errors.BenchError` unless ``--max-frames`` and ``--repeat`` are
    at least 1."""
    for option in ("max_frames", "repeat"):
        value = getattr(args, option)
        if value < 1:
            raise BenchError(f"--{option.replace('_', '-')} {value}: must be at least 1")


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Measure every codec on the same frames; returns the JSON-ready report."""
    from protocol.codecs import step_for
    from protocol.frame import FapFrame
    from protocol.messages import Codec, DeltaFrame, FapMessage
    from protocol.wire import encode

    check_args(args)
    quick = bool(getattr(args, "quick", False))
    max_frames = min(args.max_frames, 300) if quick else args.max_frames
    repeat = 2 if quick else args.repeat
    if args.synthetic:
        deltas, diag, info = _synthetic_deltas(max_frames)
    else:
        deltas, diag, info = _real_deltas(args.fap_dir, max_frames, reader_options(args))
    if len(deltas) == 0:
        raise BenchError(
            f"no frames to measure: the .fap files under {args.fap_dir} have no frames "
            f"(skipped: {', '.join(info.get('skipped', {})) or 'none'}); pass another "
            "--fap-dir, or --synthetic"
        )
    frames = list(deltas)
    vertices = int(deltas.shape[1])
    step = step_for(diag)
    budget = 1e-4 * diag
    print(
        f"codec bench: {len(frames)} frames, V = {vertices}, step = {step:.3g} "
        f"(budget {budget:.3g} mesh units)",
        file=sys.stderr,
    )
    results: dict[str, Any] = {}
    for name, (enc, dec, in_v1) in _candidates(vertices, step).items():
        payloads = [enc(d) for d in frames]
        sizes = np.array([len(p) for p in payloads])
        decoded = [dec(p) for p in payloads]
        err = max(float(np.abs(a - b).max()) for a, b in zip(decoded, frames, strict=True))
        entry: dict[str, Any] = {
            "in_protocol_v1": in_v1,
            "bytes_mean": round(float(sizes.mean()), 1),
            "bytes_p50": int(np.percentile(sizes, 50)),
            "bytes_p95": int(np.percentile(sizes, 95)),
            "bytes_max": int(sizes.max()),
            "frames_over_goal": round(float(np.mean(sizes > GOAL_BYTES)), 4),
            "encode_us": round(_time_per_frame(enc, frames, repeat), 2),
            "decode_us": round(_time_per_frame(dec, payloads, repeat), 2),
            "max_error": err,
            "max_error_over_budget": round(err / budget, 4),
        }
        codec = next((c for c in Codec if name.startswith(c.value + " ") or name == c.value), None)
        if codec is not None:
            message = encode(DeltaFrame(1 << 20, 1234.5, 1765600000.25, codec, payloads[0]))
            entry["message_overhead_bytes"] = len(message) - len(payloads[0])
        results[name] = entry
        print(
            f"  {name:<36} {entry['bytes_mean']:>9.1f} B  enc {entry['encode_us']:>7.2f} µs  "
            f"dec {entry['decode_us']:>7.2f} µs  err/budget {entry['max_error_over_budget']}",
            file=sys.stderr,
        )
    v1 = results["q16z (v1: deflate-1, zlib-wrapped)"]
    zstd = results.get("q16 + zstd-1")
    compact_frame = FapMessage(FapFrame.from_mapping({n: 100.5 for n in range(3, 69)}, number=1))
    return {
        "input": info,
        "step": step,
        "error_budget": budget,
        "codecs": results,
        "goal_bytes_per_frame": GOAL_BYTES,
        "q16z_mean_meets_goal": bool(v1["bytes_mean"] <= GOAL_BYTES),
        "q16z_p95_meets_goal": bool(v1["bytes_p95"] <= GOAL_BYTES),
        "q16z_within_error_budget": bool(v1["max_error"] <= budget * (1 + 1e-6)),
        "deflate_vs_zstd": None
        if zstd is None
        else {
            "bytes_ratio": round(v1["bytes_mean"] / zstd["bytes_mean"], 3),
            "encode_ratio": round(v1["encode_us"] / max(zstd["encode_us"], 1e-9), 2),
            "decode_ratio": round(v1["decode_us"] / max(zstd["decode_us"], 1e-9), 2),
        },
        "fap_message_bytes_all_66": len(encode(compact_frame)),
    }
