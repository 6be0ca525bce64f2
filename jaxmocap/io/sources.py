"""Frame sources: a sequence file (``.npz``), a video file, a folder of images and a
live camera, each yielding :class:`Frame` (its index in the input, its time in s, the
BGR image) with the ``camera`` of its frames, ``fps``, the ``background`` frames of
the empty scene, and limits.  :func:`open_source` picks one from typed
:class:`SourceOptions`.

Background frames (:class:`Leading` or a file): the first N frames or seconds of the
input, or another video, ``.npz`` file or image folder; a sequence file brings its own.
Intrinsics: a sequence file's own, else from a horizontal field of view (default
55 degrees) or given explicitly.

A live camera (:class:`CameraSource`) is read by a capture thread that keeps only the
newest frame: frames that arrive while the tracker is busy are dropped (counted in
``dropped``) rather than making it fall behind.
"""

from __future__ import annotations

import abc
import dataclasses
import math
import re
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

from ..camera import Camera

__all__ = ["Frame", "Leading", "SourceOptions", "Source", "SequenceSource", "VideoSource", "ImageFolderSource",
           "CameraSource", "open_source", "check_input", "parse_frames_or_seconds", "parse_background",
           "image_files", "read_frames", "DEFAULT_HFOV_DEG", "DEFAULT_FPS", "IMAGE_SUFFIXES"]

#: Field of view assumed for video, image and camera input without intrinsics, degrees.
DEFAULT_HFOV_DEG = 55.0
#: Frame rate assumed for a video that declares none, and for an image folder.
DEFAULT_FPS = 25.0
#: The image files an image folder's frames are read from.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def _stderr(msg: str) -> None:
    print(f"jaxmocap: {msg}", file=sys.stderr, flush=True)


class Frame(NamedTuple):
    index: int  # position in the input (background frames included)
    time_s: float  # time in the input (capture time for a camera)
    image: np.ndarray  # (H, W, 3) BGR uint8


def parse_frames_or_seconds(text: str, what: str) -> tuple[str, float] | None:
    """``"40"`` -> ("frames", 40); ``"2s"`` / ``"2.5 s"`` -> ("seconds", 2.5); else None
    (not a count: e.g. a file name)."""
    s = str(text).strip().lower()
    m = re.fullmatch(r"(\d+(?:\.\d*)?|\.\d+)\s*(s|sec|secs|seconds?)", s)
    if m:
        v = float(m.group(1))
        if v <= 0:
            raise ValueError(f"{what}: a duration must be positive, got {text!r}")
        return "seconds", v
    if re.fullmatch(r"\d+", s):
        n = int(s)
        if n <= 0:
            raise ValueError(f"{what}: a frame count must be positive, got {text!r}")
        return "frames", float(n)
    return None


@dataclasses.dataclass(frozen=True)
class Leading:
    """The first ``frames`` frames, or the first ``seconds`` seconds, of the input:
    frames of the empty scene."""

    frames: int | None = None
    seconds: float | None = None

    def __post_init__(self):
        if (self.frames is None) == (self.seconds is None):
            raise ValueError(f"Leading: give frames or seconds, exactly one (got {self.frames}, {self.seconds})")
        if self.frames is not None and not self.frames >= 1:
            raise ValueError(f"--background: a frame count must be positive, got {self.frames}")
        if self.seconds is not None and not (math.isfinite(self.seconds) and self.seconds > 0):
            raise ValueError(f"--background: a duration must be positive, got {self.seconds}")

    def count(self, fps: float) -> int:
        """The number of frames at ``fps`` frames per second."""
        return int(self.frames) if self.frames is not None else max(1, int(round(self.seconds * fps)))

    def __str__(self) -> str:
        return str(self.frames) if self.frames is not None else f"{self.seconds:g}s"


def parse_background(text: str) -> Leading | Path:
    """``--background``: a frame count (``40``), a duration (``2s``) or an existing file or folder."""
    spec = parse_frames_or_seconds(text, "--background")
    if spec is not None:
        kind, v = spec
        return Leading(frames=int(v)) if kind == "frames" else Leading(seconds=v)
    if not Path(text).exists():
        raise FileNotFoundError(f"--background: {text!r} is neither a frame count (40), a duration (2s) nor an "
                                "existing video/.npz file or image folder")
    return Path(text)


@dataclasses.dataclass(frozen=True)
class SourceOptions:
    """How to read an input.  ``background``: the empty-scene frames (None: a sequence
    file's own); ``hfov_deg`` / ``intrinsics`` (fx, fy, cx, cy in pixels of the input
    frames): the camera of a video, image folder or live camera (default
    :data:`DEFAULT_HFOV_DEG`), also overriding a sequence file's; ``max_frames`` and
    ``seconds`` (of the input for files, of wall-clock time for a camera) limit the
    frames tracked; ``fps``: an image folder's frame rate (default :data:`DEFAULT_FPS`);
    ``delay_s``: a camera's wait after recording the background (default 3 s)."""

    background: Leading | Path | None = None
    hfov_deg: float | None = None
    intrinsics: tuple[float, float, float, float] | None = None
    max_frames: int | None = None
    seconds: float | None = None
    fps: float | None = None
    delay_s: float | None = None

    def __post_init__(self):
        if self.max_frames is not None and self.max_frames < 1:
            raise ValueError(f"--max-frames must be at least 1, got {self.max_frames}")
        if self.seconds is not None and not (math.isfinite(self.seconds) and self.seconds > 0):
            raise ValueError(f"--seconds must be a positive number, got {self.seconds}")
        if self.hfov_deg is not None and not (0 < self.hfov_deg < 180):
            raise ValueError(f"--hfov must be between 0 and 180 degrees, got {self.hfov_deg}")
        if self.hfov_deg is not None and self.intrinsics is not None:
            raise ValueError("give either --hfov or --intrinsics, not both")
        if self.intrinsics is not None and (len(self.intrinsics) != 4 or not all(map(math.isfinite, self.intrinsics))
                                            or min(self.intrinsics[:2]) <= 0):
            raise ValueError(f"--intrinsics must be four finite numbers fx,fy,cx,cy with positive focal lengths, "
                             f"got {self.intrinsics}")
        if self.fps is not None and not (math.isfinite(self.fps) and 0 < self.fps <= 1000):
            raise ValueError(f"--fps must be a frame rate between 0 and 1000, got {self.fps}")
        if self.delay_s is not None and not (math.isfinite(self.delay_s) and self.delay_s >= 0):
            raise ValueError(f"--delay must be a number of seconds >= 0, got {self.delay_s}")
        if isinstance(self.background, Path) and not self.background.exists():
            raise FileNotFoundError(f"--background: {self.background} does not exist")

    def camera_for(self, width: int, height: int, default: Camera | None = None) -> Camera:
        """The camera of frames of ``width`` x ``height``: the intrinsics, the field of
        view, else ``default`` (else the default field of view)."""
        if self.intrinsics is not None:
            return Camera(int(width), int(height), *map(float, self.intrinsics))
        if self.hfov_deg is not None or default is None:
            return Camera.from_fov(int(width), int(height),
                                   self.hfov_deg if self.hfov_deg is not None else DEFAULT_HFOV_DEG)
        return default

    def limit(self, fps: float) -> int | None:
        """The most frames to track (None: no limit) from ``max_frames`` and ``seconds`` at ``fps``."""
        n = self.max_frames
        if self.seconds is not None:
            k = max(1, int(math.floor(self.seconds * fps + 1e-9)))
            n = k if n is None else min(n, k)
        return n


def _check_size(frames: np.ndarray, width: int, height: int, what: str) -> np.ndarray:
    if frames.ndim != 4 or frames.shape[-1] != 3:
        raise ValueError(f"{what}: expected colour frames, got an array of shape {frames.shape}")
    if (frames.shape[2], frames.shape[1]) != (width, height):
        raise ValueError(f"{what}: frames are {frames.shape[2]}x{frames.shape[1]} but the input is {width}x{height}; "
                         "the background must come from the same camera at the same size")
    return frames


def _sane_fps(fps: float) -> bool:
    return math.isfinite(fps) and 0 < fps <= 1000


def _read_video(path: Path, what: str) -> np.ndarray:
    """All frames of a video file."""
    if not path.exists():
        raise FileNotFoundError(f"{what}: {path} does not exist")
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise ValueError(f"{what}: cannot read {path} as a video (OpenCV could not open it: not a video, an "
                             "unsupported codec, or a truncated file)")
        out = []
        while True:
            ok, f = cap.read()
            if not ok:
                break
            out.append(f)
    finally:
        cap.release()
    if not out:
        raise ValueError(f"{what}: {path} has zero readable frames (an empty or truncated video?)")
    return np.stack(out)


def _natural_key(path: Path):
    return [(0, int(t), "") if t.isdigit() else (1, 0, t) for t in re.split(r"(\d+)", path.name.lower()) if t]


def image_files(folder: Path) -> list[Path]:
    """The PNG and JPEG files of ``folder`` in natural order (``f2.png`` before ``f10.png``)."""
    return sorted((p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES),
                  key=_natural_key)


def _read_image(path: Path) -> np.ndarray | None:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    return None if img is None or img.ndim != 3 else img


def _read_images(files: list[Path], what: str) -> np.ndarray:
    out = []
    for p in files:
        img = _read_image(p)
        if img is None:
            raise ValueError(f"{what}: cannot read {p} as an image (a corrupt or truncated file?)")
        if out and img.shape != out[0].shape:
            raise ValueError(f"{what}: {p} is {img.shape[1]}x{img.shape[0]}, not {out[0].shape[1]}x"
                             f"{out[0].shape[0]} like {files[0].name}; the images must have one size")
        out.append(img)
    return np.stack(out)


def _load_frames(p: Path, what: str, from_sequence) -> np.ndarray:
    """The frames of an image folder, a video, or ``from_sequence(sequence)`` of a .npz."""
    if p.is_dir():
        files = image_files(p)
        if not files:
            raise ValueError(f"{what}: the folder {p} holds no PNG or JPEG images")
        return _read_images(files, what)
    if p.suffix.lower() == ".npz":
        from ..sequence import load_sequence

        return np.asarray(from_sequence(load_sequence(p)))
    return _read_video(p, what)


def read_frames(path) -> np.ndarray:
    """Every frame (T, H, W, 3) BGR uint8 of a sequence file (its ``frames``, not its
    background), a video file or a folder of PNG/JPEG images, in the order the sources
    read them: the rows that ``--keypoints`` lines up with (a video's empty-scene frames
    included).  Raises with a clear message for input it cannot read."""
    p = Path(path)
    if p.suffix.lower() == ".npz" and not p.is_dir() and not p.is_file():
        raise FileNotFoundError(f"the input: {p} does not exist")
    return _load_frames(p, "the input", lambda seq: seq.frames)


def load_background_file(path: Path, width: int, height: int) -> np.ndarray:
    """Empty-scene frames from a video, an image folder or a .npz sequence (its
    ``background``, else its frames), checked to be ``width`` x ``height``."""
    p = Path(path)
    frames = _load_frames(p, "--background", lambda seq: seq.background if len(seq.background) else seq.frames)
    if len(frames) == 0:
        raise ValueError(f"--background: {p} has zero frames")
    return _check_size(np.asarray(frames), width, height, f"--background {p}")


class Source(abc.ABC):
    """Frames to track: ``camera`` (intrinsics at the frames' size), ``fps``,
    ``background`` (N, H, W, 3) (a camera: after :meth:`prepare`), ``n_frames`` expected
    (None: unknown), ``live``, ``dropped`` (frames never tracked), ``warnings`` (about
    the input, e.g. a truncated file)."""

    name: str = ""
    camera: Camera
    fps: float = DEFAULT_FPS
    background: np.ndarray | None = None
    n_frames: int | None = None
    live: bool = False
    dropped: int = 0
    warnings: list[str]

    def prepare(self) -> None:
        """Anything to do before the first frame (a camera records the background)."""

    @abc.abstractmethod
    def frames(self) -> Iterator[Frame]:
        """The frames to track, in order."""

    @property
    def capture_fps(self) -> float:
        """The rate frames came in at (a camera: measured; a file: ``fps``)."""
        return self.fps

    def close(self) -> None:
        """Release the input."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class SequenceSource(Source):
    """A ``.npz`` sequence file (:func:`jaxmocap.load_sequence`): its camera, frame rate
    and background frames unless the options say otherwise."""

    def __init__(self, path, options: SourceOptions = SourceOptions()):
        from ..sequence import load_sequence

        self.path = Path(path)
        self.name = self.path.stem
        self.warnings: list[str] = []
        seq = load_sequence(self.path)
        self.sequence = seq
        frames = seq.frames
        if len(frames) == 0:
            raise ValueError(f"{self.path} has zero frames: nothing to track")
        self.fps = float(seq.fps) if _sane_fps(seq.fps) else DEFAULT_FPS
        H, W = frames.shape[1:3]
        self.camera = options.camera_for(W, H, default=seq.camera)
        self.start = 0
        bg = options.background
        if bg is None:
            if len(seq.background) == 0:
                raise ValueError(f"{self.path} has no background frames: pass --background N (the first N frames "
                                 "show the empty scene) or --background FILE")
            self.background = seq.background
        elif isinstance(bg, Leading):
            n_bg = bg.count(self.fps)
            if n_bg >= len(frames):
                raise ValueError(f"--background {bg}: {n_bg} background frames but {self.path} has only "
                                 f"{len(frames)} frames; nothing would be left to track")
            self.background, self.start = frames[:n_bg], n_bg
        else:
            self.background = load_background_file(bg, W, H)
        limit = options.limit(self.fps)
        self.stop = len(frames) if limit is None else min(len(frames), self.start + limit)
        self.n_frames = self.stop - self.start

    def frames(self) -> Iterator[Frame]:
        for i in range(self.start, self.stop):
            yield Frame(i, i / self.fps, self.sequence.frames[i])


class VideoSource(Source):
    """A video file (anything OpenCV reads), read frame by frame."""

    def __init__(self, path, options: SourceOptions = SourceOptions()):
        self.path = Path(path)
        self.name = self.path.stem
        if not self.path.exists():
            raise FileNotFoundError(f"the input {self.path} does not exist")
        self.warnings: list[str] = []
        self._cap = cv2.VideoCapture(str(self.path))
        if not self._cap.isOpened():
            self._cap.release()
            raise ValueError(f"cannot read {self.path} as a video: OpenCV could not open it (not a video, an "
                             "unsupported codec, or a truncated file)")
        try:
            self._open(options)
        except BaseException:
            self._cap.release()
            raise

    def _open(self, options: SourceOptions) -> None:
        ok, first = self._cap.read()
        if not ok:
            raise ValueError(f"{self.path} has zero readable frames (an empty or truncated video?)")
        fps = self._cap.get(cv2.CAP_PROP_FPS)
        if not _sane_fps(fps):
            self.warnings.append(f"{self.path} declares no frame rate; assuming {DEFAULT_FPS:g} fps")
            fps = DEFAULT_FPS
        self.fps = float(fps)
        declared = self._cap.get(cv2.CAP_PROP_FRAME_COUNT)
        self.declared = int(declared) if math.isfinite(declared) and declared > 0 else None
        H, W = first.shape[:2]
        self.camera = options.camera_for(W, H)
        self._pending = [first]
        self._read = 0  # frames taken from the capture so far
        self.start = 0
        bg = options.background
        if bg is None:
            raise ValueError(f"a video needs frames of the empty scene for the background model: pass "
                             f"--background 2s (or a frame count, e.g. 40) if {self.path.name} starts with the empty "
                             "scene, or --background FILE")
        if isinstance(bg, Leading):
            n_bg = bg.count(self.fps)
            frames = []
            while len(frames) < n_bg and (f := self._next()) is not None:
                frames.append(f)
            if len(frames) < n_bg or self._peek() is None:
                raise ValueError(f"--background {bg}: {self.path} has only {self._read} readable frames, "
                                 f"not more than the {n_bg} background frames; nothing would be left to track")
            self.background, self.start = np.stack(frames), n_bg
        else:
            self.background = load_background_file(bg, W, H)
        self.limit = options.limit(self.fps)
        if self.declared is not None:
            n = max(self.declared - self.start, 0)
            self.n_frames = n if self.limit is None else min(n, self.limit)
        else:
            self.n_frames = self.limit

    def _next(self) -> np.ndarray | None:
        if self._pending:
            f = self._pending.pop(0)
        else:
            ok, f = self._cap.read()
            if not ok:
                return None
        self._read += 1
        return f

    def _peek(self) -> np.ndarray | None:
        if not self._pending:
            ok, f = self._cap.read()
            if not ok:
                return None
            self._pending.append(f)
        return self._pending[0]

    def frames(self) -> Iterator[Frame]:
        n = 0
        shape = None
        while self.limit is None or n < self.limit:
            f = self._next()
            if f is None:
                break
            if shape is None:
                shape = f.shape
            elif f.shape != shape:
                self.warnings.append(f"frame {self._read - 1} of {self.path} has another size {f.shape[1]}x"
                                     f"{f.shape[0]}; stopped reading there")
                break
            i = self._read - 1
            yield Frame(i, i / self.fps, f)
            n += 1
        if self.declared is not None and self._read < self.declared - 1 and (self.limit is None or n < self.limit):
            self.warnings.append(
                f"{self.path} ended after {self._read} of the {self.declared} frames its header declares (a "
                f"truncated file?); tracked the {n} frames that could be read")

    def close(self) -> None:
        self._cap.release()


class ImageFolderSource(Source):
    """A folder of PNG/JPEG images, one frame each, in natural file-name order, at
    ``options.fps`` (default :data:`DEFAULT_FPS`)."""

    def __init__(self, path, options: SourceOptions = SourceOptions()):
        self.path = Path(path)
        self.name = self.path.resolve().name or "images"
        self.warnings: list[str] = []
        if not self.path.is_dir():
            raise FileNotFoundError(f"the input {self.path} is not a folder")
        self.files = image_files(self.path)
        if not self.files:
            raise ValueError(f"the input {self.path} is a folder without PNG or JPEG images ({', '.join(IMAGE_SUFFIXES)}"
                             "); give a folder of images, a video or a .npz sequence")
        self.fps = float(options.fps) if options.fps is not None else DEFAULT_FPS
        first = _read_images(self.files[:1], str(self.path))
        H, W = first.shape[1:3]
        self.camera = options.camera_for(W, H)
        self.start = 0
        bg = options.background
        if bg is None:
            raise ValueError(f"an image folder needs frames of the empty scene for the background model: pass "
                             f"--background 2s (or a frame count, e.g. 40) if the first images of {self.path.name} "
                             "show the empty scene, or --background FILE")
        if isinstance(bg, Leading):
            n_bg = bg.count(self.fps)
            if n_bg >= len(self.files):
                raise ValueError(f"--background {bg}: {n_bg} background frames but {self.path} holds only "
                                 f"{len(self.files)} images; nothing would be left to track")
            self.background, self.start = _read_images(self.files[:n_bg], f"--background {bg}"), n_bg
            _check_size(self.background, W, H, f"--background {bg}")
        else:
            self.background = load_background_file(bg, W, H)
        limit = options.limit(self.fps)
        self.stop = len(self.files) if limit is None else min(len(self.files), self.start + limit)
        self.n_frames = self.stop - self.start

    def frames(self) -> Iterator[Frame]:
        size = (self.camera.height, self.camera.width, 3)
        for i in range(self.start, self.stop):
            img = _read_image(self.files[i])
            if img is None or img.shape != size:
                why = "cannot be read as an image" if img is None else f"is {img.shape[1]}x{img.shape[0]}, not " \
                    f"{self.camera.width}x{self.camera.height}"
                self.warnings.append(f"{self.files[i]} {why}; stopped reading there, after {i - self.start} frames")
                return
            yield Frame(i, i / self.fps, img)


def _open_camera(index: int):
    """The OpenCV capture of camera ``index`` (a separate function so that tests can
    replace the device).  OpenCV's own warnings about a missing device are silenced:
    the caller reports it."""
    log = getattr(getattr(cv2, "utils", None), "logging", None)
    old = log.getLogLevel() if log is not None else None
    if log is not None:
        log.setLogLevel(log.LOG_LEVEL_ERROR)
    try:
        return cv2.VideoCapture(int(index))
    finally:
        if log is not None:
            log.setLogLevel(old)


class CameraSource(Source):
    """A live camera: :meth:`prepare` records the background (a :class:`Leading`
    count), waits ``delay_s`` and starts a capture thread that keeps only the newest
    frame; frames that arrive while the tracker is busy are dropped (:attr:`dropped`).
    ``note`` receives the messages for the person in front of the camera."""

    live = True

    def __init__(self, index: int, options: SourceOptions = SourceOptions(), note: Callable[[str], None] = _stderr):
        self.index = int(index)
        self.name = f"camera{self.index}"
        self.note = note
        self.warnings: list[str] = []
        if options.background is None:
            raise ValueError("live tracking needs frames of the empty scene for the background model: pass "
                             "--background 2s (recorded first; keep out of view) or --background FILE")
        self._cap = _open_camera(self.index)
        if self._cap is None or not self._cap.isOpened():
            if self._cap is not None:
                self._cap.release()
            raise RuntimeError(f"cannot open camera {self.index}: no camera with that index, or it is in use (try "
                               "another --camera index, or track a video file)")
        ok, first = self._cap.read()
        if not ok or first is None:
            self._cap.release()
            raise RuntimeError(f"camera {self.index} opened but delivers no frames (in use by another program?)")
        self._t0 = time.monotonic()
        self._captured = 1
        fps = self._cap.get(cv2.CAP_PROP_FPS)
        self.fps = float(fps) if _sane_fps(fps) else 30.0
        H, W = first.shape[:2]
        self.camera = options.camera_for(W, H)
        self.limit = options.max_frames
        self.seconds = options.seconds
        self.delay = 3.0 if options.delay_s is None else float(options.delay_s)
        self._first = first
        self._thread = None
        self._stop = threading.Event()
        self._cond = threading.Condition()
        self._latest: Frame | None = None
        self._failed: str | None = None
        self._n_bg = None
        if isinstance(options.background, Leading):
            self._n_bg = options.background.count(self.fps)
        else:
            try:
                self.background = load_background_file(options.background, W, H)
            except BaseException:
                self._cap.release()
                raise

    def _read(self) -> Frame | None:
        if self._first is not None:
            f, self._first = self._first, None
            return Frame(0, 0.0, f)
        ok, f = self._cap.read()
        if not ok or f is None:
            return None
        fr = Frame(self._captured, time.monotonic() - self._t0, f)
        self._captured += 1
        return fr

    def prepare(self) -> None:
        """Record the background (if it is a count), wait ``delay`` seconds, start capturing."""
        if self._thread is not None:
            return
        if self.background is None:
            self.note(f"recording {self._n_bg} frames of the empty scene from camera {self.index}: keep out of view")
            bg = []
            while len(bg) < self._n_bg:
                fr = self._read()
                if fr is None:
                    raise RuntimeError(f"camera {self.index} stopped delivering frames while recording the background")
                bg.append(fr.image)
            self.background = np.stack(bg)
            t = time.monotonic() - self._t0
            if t > 0.2 and len(bg) > 5:  # measured capture rate
                self.fps = len(bg) / t
        if self.delay > 0:
            self.note(f"step into view, upright and facing the camera, arms hanging: tracking starts in "
                      f"{self.delay:g} s")
            end = time.monotonic() + self.delay
            while time.monotonic() < end:
                if self._read() is None:
                    raise RuntimeError(f"camera {self.index} stopped delivering frames")
        self._thread = threading.Thread(target=self._grab, name=f"camera{self.index}-grab", daemon=True)
        self._thread.start()

    def _grab(self) -> None:
        while not self._stop.is_set():
            fr = self._read()
            with self._cond:
                if fr is None:
                    self._failed = f"camera {self.index} stopped delivering frames"
                    self._cond.notify_all()
                    return
                if self._latest is not None:
                    self.dropped += 1  # never taken: the tracker was busy
                self._latest = fr
                self._cond.notify_all()

    def _take(self) -> Frame | None:
        with self._cond:
            while self._latest is None and self._failed is None:
                self._cond.wait(0.5)
            fr, self._latest = self._latest, None
            return fr

    def frames(self) -> Iterator[Frame]:
        self.prepare()
        t_start = time.monotonic()
        n = 0
        while self.limit is None or n < self.limit:
            if self.seconds is not None and time.monotonic() - t_start >= self.seconds:
                break
            fr = self._take()
            if fr is None:
                self.note(self._failed or f"camera {self.index} stopped")
                break
            yield fr
            n += 1

    @property
    def capture_fps(self) -> float:
        t = time.monotonic() - self._t0
        return self._captured / t if t > 0.5 and self._captured > 5 else self.fps

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._cap.release()


def check_input(input, camera: int | None) -> None:
    """The checks of an input that need no file: exactly one of a path and a camera index."""
    if camera is not None and input is not None:
        raise ValueError(f"give either INPUT or --camera, not both (got {str(input)!r} and --camera {camera})")
    if camera is None and input is None:
        raise ValueError("no input: give a sequence file (.npz), a video file, a folder of images, or --camera INDEX")
    if camera is not None and camera < 0:
        raise ValueError(f"--camera must be a camera index >= 0, got {camera}")


def open_source(input=None, *, camera: int | None = None, options: SourceOptions = SourceOptions(),
                note: Callable[[str], None] = _stderr) -> Source:
    """The source of ``input`` (a ``.npz`` sequence, a folder of images or a video file)
    or of live camera ``camera``; raises with a clear message for input it cannot use."""
    check_input(input, camera)
    if camera is not None:
        return CameraSource(camera, options, note)
    p = Path(input)
    if options.fps is not None and p.exists() and not p.is_dir():
        raise ValueError(f"--fps sets the frame rate of a folder of images; {p} brings its own")
    if p.is_dir():
        return ImageFolderSource(p, options)
    if p.suffix.lower() == ".npz":
        return SequenceSource(p, options)
    return VideoSource(p, options)
