"""Sinks of tracked frames, and the one loop that feeds them: :func:`track_source`
pushes each frame of a source (:mod:`jaxmocap.io.sources`) through a
:class:`jaxmocap.track.Session` and hands the frame and its estimate to every sink.

A sink is told the source and session (:meth:`Sink.start`), gets every frame as it is
tracked (:meth:`Sink.add`) and writes what needs the whole track at the end
(:meth:`Sink.finish`, also after a failure or Ctrl-C, for the frames tracked), or
:meth:`Sink.abort` when nothing was tracked.  Files are written atomically, so an
earlier run's file is replaced only by a complete new one.

Sinks: :class:`OverlaySink` (overlay.mp4, frame by frame), :class:`StreamSink` (BAPs
over TCP, paced at no more than a file's frame rate), :class:`BapFileSink`,
:class:`BvhSink`, :class:`TrackCsvSink`, :class:`TrackJsonSink`;
:func:`output_sinks` is the set ``jaxmocap track --out DIR`` writes.
"""

from __future__ import annotations

import abc
import dataclasses
import enum
import os
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from ..track import Session, Track
from ..trackers import FrameEstimate
from .sources import Frame, Source

__all__ = ["Status", "Outcome", "Sink", "OverlaySink", "StreamSink", "BapFileSink", "BvhSink", "TrackCsvSink",
           "TrackJsonSink", "OUTPUT_FILES", "output_sinks", "prepare_out_dir", "track_source"]

#: The files :func:`output_sinks` writes.
OUTPUT_FILES = ("track.bap", "track.bvh", "overlay.mp4", "track.csv", "track.json")


def _stderr(msg: str) -> None:
    print(f"jaxmocap: {msg}", file=sys.stderr, flush=True)


class Status(enum.Enum):
    """How a run ended."""

    COMPLETE = "complete"
    FAILED = "failed"  # a frame after the first failed; the frames before it were kept
    INTERRUPTED = "interrupted"  # Ctrl-C after the first frame


@dataclasses.dataclass
class Outcome:
    """A finished run: the ``track`` of the frames tracked (their input ``indices`` and
    ``times``), how it ended (``status``, ``error``), the ``warnings`` raised meanwhile,
    its wall-clock ``wall_s``, and the files the sinks wrote (``written``)."""

    track: Track
    indices: np.ndarray
    times: np.ndarray
    status: Status
    error: str | None
    warnings: list[str]
    wall_s: float
    source: Source
    session: Session
    written: list[Path] = dataclasses.field(default_factory=list)

    @property
    def n_frames(self) -> int:
        return self.track.n_frames

    @property
    def bap_fps(self) -> float:
        """The BAP header's rate: the input's (a camera: the rate it delivered frames at)."""
        return self.source.capture_fps if self.source.live else self.source.fps

    @property
    def motion_fps(self) -> float:
        """The rate of the tracked frames (a camera: measured over the frames tracked)."""
        n = self.n_frames
        if not self.source.live or n < 2:
            return self.source.fps
        span = float(self.times[-1] - self.times[0])
        return (n - 1) / span if span > 0 else self.source.fps


class Sink(abc.ABC):
    """Receives tracked frames (see the module docstring)."""

    source: Source
    session: Session

    def start(self, source: Source, session: Session) -> None:
        """Before the first frame."""
        self.source, self.session = source, session

    @abc.abstractmethod
    def add(self, frame: Frame, estimate: FrameEstimate) -> None:
        """One tracked frame."""

    @abc.abstractmethod
    def finish(self, outcome: Outcome) -> list[Path]:
        """After the last frame tracked (at least one): write; returns the files written."""

    def abort(self) -> None:
        """Nothing was tracked: leave everything as it was."""


class OverlaySink(Sink):
    """``path`` (.mp4): each frame with the projected model and a top-down view,
    written as it is tracked (to a ``.part.mp4``, moved into place at the end)."""

    def __init__(self, path):
        self.path = Path(path)
        self._writer = None

    def add(self, frame: Frame, estimate: FrameEstimate) -> None:
        if self._writer is None:
            from .overlay import OverlayWriter

            self._writer = OverlayWriter(self.path, camera=self.source.camera, fps=self.source.fps,
                                         model=self.session.model, shape=self.session.shape)
        self._writer.write(frame.image, estimate.angles, estimate.translation, joints_cam_mm=estimate.joints_cam_mm,
                           text=f"frame {frame.index}  F {estimate.region_residual:.2f}  "
                                f"D_C {estimate.edge_residual:.1f} px")

    def finish(self, outcome: Outcome) -> list[Path]:
        return [p for p in [self._writer.close() if self._writer is not None else None] if p is not None]

    def abort(self) -> None:
        if self._writer is not None:
            self._writer.close()


class StreamSink(Sink):
    """Each frame's BAPs to the receivers of ``server`` (:class:`jaxmocap.io.BapServer`)
    as soon as it is tracked; a file input no faster than its frame rate."""

    def __init__(self, server):
        self.server = server
        self._t0 = None
        self._sent = 0

    def add(self, frame: Frame, estimate: FrameEstimate) -> None:
        if not self.source.live:
            now = time.monotonic()
            self._t0 = now if self._t0 is None else self._t0
            wait = self._t0 + self._sent / self.source.fps - now
            if wait > 0:
                time.sleep(wait)
        self.server.send(frame.index, estimate.angles)
        self._sent += 1

    def finish(self, outcome: Outcome) -> list[Path]:
        return []


class BapFileSink(Sink):
    """``path``: the motion as an MPEG-4 BAP 3.1 file, with the input's frame numbers."""

    def __init__(self, path):
        self.path = Path(path)

    def add(self, frame: Frame, estimate: FrameEstimate) -> None:
        pass  # written from the whole track at the end

    def finish(self, outcome: Outcome) -> list[Path]:
        from .bap import write_bap

        return [write_bap(self.path, outcome.track.angles, fps=outcome.bap_fps, name=outcome.source.name or "jaxmocap",
                          frame_indices=outcome.indices)]


class BvhSink(Sink):
    """``path``: the motion as BVH on the calibrated skeleton."""

    def __init__(self, path):
        self.path = Path(path)

    def add(self, frame: Frame, estimate: FrameEstimate) -> None:
        pass  # written from the whole track at the end

    def finish(self, outcome: Outcome) -> list[Path]:
        from .bvh import write_bvh

        tr = outcome.track
        return [write_bvh(self.path, tr.angles, tr.translation, fps=outcome.motion_fps, shape=tr.shape,
                          proportions=outcome.session.model.proportions)]


class TrackCsvSink(Sink):
    """``path``: track.csv (:mod:`jaxmocap.io.trackfile`)."""

    def __init__(self, path):
        self.path = Path(path)

    def add(self, frame: Frame, estimate: FrameEstimate) -> None:
        pass  # written from the whole track at the end

    def finish(self, outcome: Outcome) -> list[Path]:
        from .trackfile import write_track_csv

        return [write_track_csv(self.path, outcome.track, outcome.indices, outcome.times)]


class TrackJsonSink(Sink):
    """``path``: track.json (:mod:`jaxmocap.io.trackfile`) with the run's status, the
    settings and ``input`` (what was tracked, as the user named it)."""

    def __init__(self, path, input: str | None = None):
        self.path, self.input = Path(path), input

    def add(self, frame: Frame, estimate: FrameEstimate) -> None:
        pass  # written from the whole track at the end

    def finish(self, outcome: Outcome) -> list[Path]:
        from .trackfile import write_track_json

        src = outcome.source
        meta = {"name": src.name, "input": self.input if self.input is not None else src.name,
                "status": outcome.status.value, "error": outcome.error, "dropped_frames": int(src.dropped),
                "working_camera": outcome.session.working_camera.to_dict(), "warnings": list(outcome.warnings),
                "wall_seconds": round(outcome.wall_s, 3), "fps": outcome.motion_fps}
        return [write_track_json(self.path, outcome.track, outcome.indices, outcome.times, meta=meta)]


def prepare_out_dir(path) -> Path:
    """Create ``path`` if needed and check that files can be written there (before tracking)."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"--out {p} exists and is not a folder; choose a folder for the outputs")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OSError(f"--out: cannot create the output folder {p} ({e.strerror or e}); choose another "
                      "folder") from None
    try:
        fd, probe = tempfile.mkstemp(dir=p, prefix=".jaxmocap-write-test-")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise OSError(f"--out: cannot write into the output folder {p} ({e.strerror or e}); choose "
                      "another folder or make it writable") from None
    return p


def output_sinks(out_dir, *, overlay: bool = True, input: str | None = None) -> list[Sink]:
    """The sinks of :data:`OUTPUT_FILES` in ``out_dir`` (checked writable first;
    ``overlay=False`` leaves out overlay.mp4)."""
    d = prepare_out_dir(out_dir)
    sinks: list[Sink] = [OverlaySink(d / "overlay.mp4")] if overlay else []
    return sinks + [BapFileSink(d / "track.bap"), BvhSink(d / "track.bvh"), TrackCsvSink(d / "track.csv"),
                    TrackJsonSink(d / "track.json", input)]


def track_source(source: Source, session: Session, sinks: Sequence[Sink] = (), *, progress: bool = True,
                 note: Callable[[str], None] = _stderr, keypoints=None) -> Outcome:
    """Track every frame of ``source`` (prepared) with ``session``, handing each to the
    ``sinks``; then let each sink finish.  ``keypoints``: a 2-D detector's (T, K, 3) of
    the input's frames by their index (:func:`jaxmocap.keypoints.load_keypoints`), each
    pushed with its frame; a frame past the last row fails the run there.

    A failure or Ctrl-C at the first frame aborts the sinks (nothing is written) and
    raises (RuntimeError naming the frame and the cause, or KeyboardInterrupt).  Later,
    the run stops there, the sinks finish with the frames tracked, and the outcome's
    ``status`` says how it ended.  Warnings raised while tracking, and the source's,
    go to ``note`` and into the outcome."""
    for s in sinks:
        s.start(source, session)
    indices: list[int] = []
    times: list[float] = []
    status, error, at = Status.COMPLETE, None, None
    caught: list[str] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=source.n_frames, desc="tracking", unit="frame", file=sys.stderr, dynamic_ncols=True,
                   mininterval=0.25)
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings(record=True) as wlist:
            warnings.simplefilter("always")
            try:
                for frame in source.frames():
                    at = frame.index
                    if keypoints is None:
                        est = session.push(frame.image)
                    elif frame.index >= len(keypoints):
                        raise ValueError(f"the keypoints have {len(keypoints)} rows, one per input frame; frame "
                                         f"{frame.index} has none (give a row per frame, confidence 0 where the "
                                         "detector found nothing)")
                    else:
                        est = session.push(frame.image, keypoints[frame.index])
                    if est is None:  # no face yet: tracking starts on the first frame that shows one
                        at = None
                        if bar is not None:
                            bar.set_postfix({"waiting": "for a face"}, refresh=False)
                            bar.update(1)
                        continue
                    indices.append(frame.index)
                    times.append(float(frame.time_s))
                    for s in sinks:
                        s.add(frame, est)
                    at = None
                    if bar is not None:
                        bar.set_postfix({"F": f"{est.region_residual:.2f}", "D_C": f"{est.edge_residual:.1f}",
                                         **({"dropped": source.dropped} if source.live else {})}, refresh=False)
                        bar.update(1)
            except KeyboardInterrupt:
                if not indices:
                    _abort(sinks)
                    raise
                where = f"at frame {at}, " if at is not None else ""
                status, error = Status.INTERRUPTED, f"interrupted {where}after {len(indices)} frames"
            except Exception as e:
                what = f"tracking failed at frame {at} ({type(e).__name__}: {e})" if at is not None else \
                    f"reading the input failed after {len(indices)} frames ({type(e).__name__}: {e})"
                if not indices:
                    _abort(sinks)
                    raise RuntimeError(f"{what}; nothing was tracked, so nothing was written") from e
                status, error = Status.FAILED, what
            finally:
                for w in wlist:
                    msg = f"{w.category.__name__}: {w.message}"
                    if msg not in caught:
                        caught.append(msg)
    finally:
        if bar is not None:
            bar.close()
        caught += [w for w in getattr(source, "warnings", []) if w not in caught]
        for msg in caught:
            note(f"warning: {msg}")
    # the files written from the whole track get the offline smoothing (a video, images,
    # a sequence: every frame is at hand); per-frame outputs and a camera's the causal one
    smoothing = 0.0 if source.live else session.config.offline_smoothing_frames
    outcome = Outcome(session.track(smoothing), np.asarray(indices, np.int64), np.asarray(times, np.float64), status,
                      error, caught, time.perf_counter() - t0, source, session)
    failed = []
    for s in sinks:
        try:
            outcome.written += s.finish(outcome)
        except Exception as e:  # the other sinks still write theirs
            failed.append(f"{type(s).__name__}: {e}")
    if failed:
        kept = f"; wrote {', '.join(map(str, outcome.written))}" if outcome.written else ""
        raise RuntimeError(f"tracked {outcome.n_frames} frames but could not write {'; '.join(failed)}{kept}")
    return outcome


def _abort(sinks: Sequence[Sink]) -> None:
    for s in sinks:
        s.abort()
