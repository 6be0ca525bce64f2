"""``jaxmocap track INPUT``: track a sequence file, a video file, a folder of images or
a live camera and write the motion as MPEG-4 BAP, BVH, an overlay video and per-frame
CSV/JSON, and/or stream it as BAPs over TCP.

INPUT is a sequence file (``.npz``, from ``jaxmocap synth`` or
:func:`jaxmocap.save_sequence`; its camera, frame rate and background frames are used),
a video file (anything OpenCV reads), a folder of PNG/JPEG images (one frame each, in
file-name order, at ``--fps``, default 25), or ``--camera INDEX`` for a live camera.
Every input goes through the same per-frame loop: each frame is tracked, then drawn,
streamed and recorded.  Live, the tracker takes the newest frame whenever it is ready
and drops the ones in between rather than falling behind; it stops on Ctrl-C, after
``--max-frames`` or ``--seconds``.  Both trackers run on every input, the particle
filter (``particle_filter`` in ``--config``) included.

The background model needs frames of the empty scene: ``--background 2s`` or
``--background 40`` takes the first 2 seconds or 40 frames of the input (a camera: it
records them first; keep out of view), ``--background FILE`` reads another video,
``.npz`` file or image folder.  A sequence file brings its own.  The first tracked
frame calibrates the model (the subject upright, facing the camera, arms hanging).

``--out DIR`` writes ``track.bap`` (MPEG-4 BAP 3.1), ``track.bvh`` (the calibrated
skeleton), ``overlay.mp4`` (the frames with the projected model and a top-down view),
``track.csv`` and ``track.json`` (per frame: angles in degrees, root translation and the
9 joints in camera mm, the residuals F and D_C, seconds).  When tracking fails or is
interrupted, the frames tracked so far are written before the command exits (with
status 2 for a failure, 130 for Ctrl-C on a file); a failure at the first frame writes
nothing and leaves earlier files alone.
"""

from __future__ import annotations

import argparse
import contextlib
import re
import sys

import numpy as np

from ..io.sinks import OUTPUT_FILES, Outcome, Sink, Status, StreamSink, output_sinks, track_source
from ..io.sources import DEFAULT_HFOV_DEG, Source, SourceOptions, check_input, open_source, parse_background
from ..track import Session, TrackerConfig
from ._options import add_tracker_options, load_initial_pose, parse_intrinsics, tracker_config

_PROG = "jaxmocap track"


def help_text(doc: str) -> str:
    """A module docstring's body as plain text for ``--help`` (reST markup removed)."""
    body = doc.split("\n\n", 1)[1]
    body = re.sub(r":(?:func|class|meth|mod|data):`~?([^`]+)`", r"\1", body)
    return body.replace("``", "'")


def _note(msg: str) -> None:
    print(f"{_PROG}: {msg}", file=sys.stderr, flush=True)


def register(sub):
    p = sub.add_parser(
        "track",
        help="track a sequence file, a video, an image folder or a camera; write BAP/BVH/overlay/CSV/JSON, "
        "stream BAPs",
        description=help_text(__doc__),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("input", nargs="?", metavar="INPUT",
                   help="a sequence file (.npz), a video file or a folder of PNG/JPEG images")
    add_input_options(p)
    g = p.add_argument_group("output")
    g.add_argument("--out", metavar="DIR", default=None,
                   help=f"write {', '.join(OUTPUT_FILES)} into DIR (created if needed)")
    g.add_argument("--no-overlay", action="store_true", help="do not write overlay.mp4")
    g.add_argument("--stream", metavar="[HOST:]PORT", default=None,
                   help="send each frame's BAPs over TCP to receivers such as `jaxmocap listen HOST:PORT`; "
                   "without HOST (or with 127.0.0.1) only this machine can connect, 0.0.0.0 accepts remote "
                   "receivers; PORT 0 picks a free one")
    g.add_argument("--stream-wait", type=int, default=0, metavar="N",
                   help="with --stream: wait for N receivers to connect before tracking starts (default 0)")
    g.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_tracker_options(p)
    p.set_defaults(func=run)
    return p


def add_input_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("input")
    g.add_argument("--camera", type=int, default=None, metavar="INDEX",
                   help="track live from OpenCV camera INDEX (0 = the first camera) instead of INPUT")
    g.add_argument("--delay", type=float, default=None, metavar="SECONDS",
                   help="camera: seconds to step into view after the background is recorded (default 3)")
    g.add_argument("--background", default=None, metavar="N|Ns|FILE",
                   help="empty-scene frames for the background model: the first N frames or N seconds ('2s') of "
                   "the input, or a separate video/.npz file or image folder (default for .npz input: its own)")
    g.add_argument("--hfov", type=float, default=None, metavar="DEG",
                   help=f"horizontal field of view of a video/images/camera, degrees (default {DEFAULT_HFOV_DEG:g})")
    g.add_argument("--intrinsics", default=None, metavar="fx,fy,cx,cy",
                   help="camera intrinsics in pixels of the input frames (instead of --hfov)")
    g.add_argument("--fps", type=float, default=None, metavar="FPS",
                   help="frame rate of a folder of images (default 25)")
    g.add_argument("--initial-pose", default=None, metavar="FILE",
                   help="start from a known pose instead of calibrating on the first frame: the true pose of the "
                   "first frame of a sequence .npz with ground truth, or the pose of the first frame and the "
                   "calibrated shape of a track.json")
    g.add_argument("--keypoints", default=None, metavar="FILE.npz",
                   help="a 2-D detector's keypoints of the input's frames, added to the costs "
                   "(jaxmocap.keypoints): 'keypoints' (T, 6, 3) x px, y px, confidence of l/r shoulder, elbow, "
                   "wrist at the input's size, one row per frame (experiments/peers/mediapipe_keypoints.py "
                   "makes them with MediaPipe Pose), or MediaPipe's landmarks as "
                   "experiments/peers/mediapipe_pose.py writes them")
    g.add_argument("--max-frames", type=int, default=None, metavar="N", help="track at most N frames")
    g.add_argument("--seconds", type=float, default=None, metavar="S",
                   help="track at most S seconds: of the input for files, of wall-clock time for a camera")


def source_options(args) -> SourceOptions:
    """The typed input options of the command line (checked; no file is opened)."""
    return SourceOptions(
        background=parse_background(args.background) if args.background is not None else None,
        hfov_deg=args.hfov, intrinsics=parse_intrinsics(args.intrinsics) if args.intrinsics is not None else None,
        max_frames=args.max_frames, seconds=args.seconds, fps=args.fps, delay_s=args.delay)


def parse_stream_address(text: str) -> tuple[str, int]:
    """``--stream`` address: ``HOST:PORT``, or ``PORT`` / ``:PORT`` on loopback; port 0 = any free port."""
    from ..io.stream import parse_host_port

    s = str(text).strip()
    if s.isdigit() or (s.startswith(":") and s[1:].isdigit()):
        s = "127.0.0.1:" + s.lstrip(":")
    try:
        if s.endswith(":0") and not s.endswith("::0"):
            return parse_host_port(s[:-2] + ":1")[0], 0
        return parse_host_port(s)
    except ValueError:
        raise ValueError(f"--stream: expected [HOST:]PORT with a port 0-65535 (0: any free port), e.g. "
                         f"127.0.0.1:5000, got {text!r}") from None


def run_tracking(source: Source, sinks: list[Sink], *, config: TrackerConfig, initial_pose=None,
                 progress: bool = True, note=_note, keypoints=None) -> Outcome:
    """Prepare ``source`` (a camera records its background), then track it frame by frame
    into ``sinks`` (:func:`jaxmocap.io.track_source`); ``initial_pose``: the
    ((angles, translation), shape) of :func:`load_initial_pose`, None to calibrate;
    ``keypoints``: (T, K, 3) of :func:`jaxmocap.keypoints.load_keypoints`."""
    source.prepare()
    if keypoints is not None and source.live:
        raise ValueError("--keypoints goes with a video, images or a sequence file, not a camera")
    pose, shape = initial_pose if initial_pose is not None else (None, None)
    session = Session(camera=source.camera, background=source.background, config=config, initial_pose=pose,
                      shape=shape)
    return track_source(source, session, sinks, progress=progress, note=note, keypoints=keypoints)


def _summary(res: Outcome) -> str:
    tr = res.track
    s = f"tracked {tr.n_frames} frames in {res.wall_s:.1f} s"
    if tr.n_frames > 1:
        s += f" ({1.0 / np.median(tr.seconds[1:]):.1f} frames/s median after the first)"
    if res.source.live:
        s += f", {res.source.dropped} camera frames dropped"
    return s


def run(args) -> int:
    try:
        return _run(args)
    except KeyboardInterrupt:
        _note("interrupted before tracking finished; the files not written by then are left as they were")
        return 130


def _run(args) -> int:
    from ..io.stream import BapServer

    check_input(args.input, args.camera)
    options = source_options(args)
    config = tracker_config(args)
    if args.stream is not None:
        host, port = parse_stream_address(args.stream)  # a bad address fails before anything is opened or written
        if args.stream_wait < 0:
            raise ValueError(f"--stream-wait must be >= 0, got {args.stream_wait}")
    elif args.stream_wait:
        raise ValueError("--stream-wait needs --stream HOST:PORT")
    init = load_initial_pose(args.initial_pose) if args.initial_pose else None
    keypoints = None
    if args.keypoints is not None:
        from ..keypoints import load_keypoints

        keypoints = load_keypoints(args.keypoints)  # a bad file fails before anything is opened or written
    sinks = output_sinks(args.out, overlay=not args.no_overlay,
                         input=str(args.input) if args.input is not None else None) if args.out is not None else []
    with contextlib.ExitStack() as stack:
        source = stack.enter_context(open_source(args.input, camera=args.camera, options=options, note=_note))
        server = None
        if args.stream is not None:
            server = BapServer(host, port, fps=source.fps, name=source.name)
            stack.callback(server.close)
            host, port = server.address[:2]
            _note(f"streaming BAPs on {host}:{port} (receive with `jaxmocap listen {host}:{port}`)")
            if args.stream_wait:
                _note(f"waiting for {args.stream_wait} receiver(s) to connect")
                while not server.wait_for_clients(args.stream_wait, timeout_s=0.5):
                    pass
            sinks.append(StreamSink(server))
        res = run_tracking(source, sinks, config=config, initial_pose=init, progress=not args.no_progress,
                           keypoints=keypoints)
        if server is not None:
            stats = server.stats()
            _note(f"stream: {len(stats)} receiver(s), {sum(x.sent for x in stats)} frames sent, "
                  f"{sum(x.dropped for x in stats)} dropped")
    written = ", ".join(str(p) for p in res.written)
    print(f"{_summary(res)}; wrote {written}" if written else _summary(res))
    if args.out is None and args.stream is None:
        _note("no --out DIR or --stream HOST:PORT given: nothing was written")
    tr = res.track
    F, D = tr.region_residual, tr.edge_residual
    print(f"residuals: F median {np.median(F):.3f} (max {F.max():.3f}), D_C median {np.median(D):.2f} px "
          f"(max {D.max():.2f} px)")
    if res.status is Status.FAILED:
        where = (f"the {tr.n_frames} frames tracked before it are in {args.out}" if res.written else
                 f"{tr.n_frames} frames were tracked before it (--out DIR keeps them)")
        raise RuntimeError(f"{res.error}; {where}")
    if res.status is Status.INTERRUPTED:
        if res.source.live:
            return 0  # Ctrl-C is how a live run ends
        _note(f"{res.error}" + (f"; wrote them to {args.out}" if res.written else ""))
        return 130
    return 0
