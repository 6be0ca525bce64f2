"""The image front end: learn the background and colour models, then turn each frame into
the :class:`~jaxmocap.observation.Observation` the costs consume."""

from __future__ import annotations

import dataclasses
from typing import Iterable, NamedTuple

import cv2
import jax.numpy as jnp
import numpy as np

from ..observation import Observation
from .background import (
    BackgroundModel,
    FrameFeatures,
    frame_features,
    make_background_model,
    open_close,
    temporal_grey_std,
)
from .colour import (
    Box,
    Ellipse,
    HSGaussian,
    box_mask,
    clip_box,
    clothes_sample_box,
    detect_faces,
    silhouette_head_box,
    skin_prior_fraction,
    skin_sample_box,
)
from .config import BackgroundNotEmptyError, FrontendConfig, FrontendError, NoFaceFoundError
from .edges import distance_map, silhouette_edges
from .segment import colour_table, compose_labels, skin_and_clothes, skin_and_clothes_from_table


_NEAR_KERNEL = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))


def _iou(a: Box, b: Box) -> float:
    ax1, ay1, bx1, by1 = a[0] + a[2], a[1] + a[3], b[0] + b[2], b[1] + b[3]
    iw, ih = max(0, min(ax1, bx1) - max(a[0], b[0])), max(0, min(ay1, by1) - max(a[1], b[1]))
    inter = iw * ih
    return inter / float(a[2] * a[3] + b[2] * b[3] - inter)


class FrontendResult(NamedTuple):
    """One frame through the front end, NumPy: ``labels`` int32 (H, W) 0 background,
    1 head, 2 arms, 3 clothes; ``foreground`` bool; ``edges`` bool;
    ``edge_distance_px`` float32."""

    labels: np.ndarray
    foreground: np.ndarray
    edges: np.ndarray
    edge_distance_px: np.ndarray

    def observation(self) -> Observation:
        return Observation(
            labels=jnp.asarray(self.labels),
            edge_distance_px=jnp.asarray(self.edge_distance_px),
            foreground=jnp.asarray(self.foreground),
        )


def check_frame(frame, what: str = "frame", shape: tuple[int, int] | None = None) -> np.ndarray:
    """A BGR uint8 (H, W, 3) frame, or a FrontendError that names the problem.

    Grey frames are refused rather than converted: the front end rests on colour
    (chrominance for the background, hue and saturation for skin and clothes), and a
    grey image turned into BGR has none."""
    f = np.asarray(frame)
    if f.ndim == 2 or (f.ndim == 3 and f.shape[2] == 1):
        raise FrontendError(
            f"{what} is a grey (single-channel) image of shape {f.shape}; the front end needs BGR colour frames "
            "(uint8, H x W x 3) because its background and skin/clothes models use chrominance"
        )
    if f.ndim != 3 or f.shape[2] not in (3, 4):
        raise FrontendError(f"{what} must be a BGR image of shape (H, W, 3), got shape {f.shape}")
    if f.shape[2] == 4:
        raise FrontendError(f"{what} has 4 channels (BGRA?); pass frame[..., :3] (BGR, uint8)")
    if f.dtype != np.uint8:
        raise FrontendError(f"{what} must be uint8 BGR (0..255), got dtype {f.dtype}; convert with np.clip(x, 0, 255).astype(np.uint8)")
    if shape is not None and f.shape[:2] != tuple(shape):
        raise FrontendError(
            f"{what} is {f.shape[1]}x{f.shape[0]} pixels but the background was learned at {shape[1]}x{shape[0]}; "
            "resize the frames (cv2.resize) or learn from background frames of this size"
        )
    return np.ascontiguousarray(f)


def check_background_frames(frames) -> np.ndarray:
    if frames is None:
        raise FrontendError("no background frames: pass a few frames (e.g. 20) of the empty scene")
    if isinstance(frames, np.ndarray) and frames.ndim == 4:
        seq = list(frames)
    elif isinstance(frames, np.ndarray) and frames.ndim in (2, 3):
        raise FrontendError(
            f"background_frames must be a list or (N, H, W, 3) array of frames, got one array of shape {frames.shape}; "
            "wrap a single frame as [frame]"
        )
    else:
        seq = list(frames)
    if len(seq) == 0:
        raise FrontendError("the list of background frames is empty: pass a few frames (e.g. 20) of the empty scene")
    first = check_frame(seq[0], "background frame 0")
    out = [first] + [check_frame(f, f"background frame {i}", first.shape[:2]) for i, f in enumerate(seq[1:], 1)]
    return np.stack(out)


@dataclasses.dataclass
class _Background:
    model: BackgroundModel
    shape: tuple[int, int]
    middle: np.ndarray  # the middle background frame
    faces: list  # faces the detector found in it


@dataclasses.dataclass
class _FaceSearch:
    frames: int = 0
    rejected: list = dataclasses.field(default_factory=list)
    in_background: list = dataclasses.field(default_factory=list)
    source: str | None = None
    not_skin: list = dataclasses.field(default_factory=list)
    inside_body: list = dataclasses.field(default_factory=list)


def fill_above(box: Box, foreground: np.ndarray) -> float:
    """The foreground share of the band two box heights tall above ``box`` (its columns;
    0 where the box is at the frame's top).  A face is at the top of the person, with
    hair and background above it; a detection on an arm or the chest has the body above
    it."""
    x, y, w, h = (int(v) for v in box)
    H, W = foreground.shape
    y0, x0, x1 = max(0, y - 2 * h), max(0, x), min(W, x + w)
    if y0 >= min(y, H) or x0 >= x1:
        return 0.0
    return float(np.asarray(foreground[y0:min(y, H), x0:x1], bool).mean())


def _scaled_boxes(boxes, big: np.ndarray, small: np.ndarray) -> list[Box]:
    """Boxes in ``big``'s pixels as boxes in ``small``'s (the same frame resized)."""
    sx, sy = small.shape[1] / big.shape[1], small.shape[0] / big.shape[0]
    return [(int(round(x * sx)), int(round(y * sy)), max(1, int(round(w * sx))), max(1, int(round(h * sy))))
            for x, y, w, h in boxes]


@dataclasses.dataclass
class _Learned:
    background: BackgroundModel
    skin: HSGaussian
    clothes: HSGaussian
    head: Ellipse
    colour_table: np.ndarray
    face_box: Box
    face_frame_index: int
    shape: tuple[int, int]


class Frontend:
    """Image front end (thesis 2.4.4.1, 3.4, 3.5.1).

    >>> fe = Frontend(FrontendConfig())
    >>> fe.learn(seq.background, seq.frames[0], next_frames=seq.frames[1:10])
    >>> obs = fe.observe(seq.frames[0])      # Observation(labels, edge_distance_px, foreground)

    ``learn`` fits the background model to the empty-scene frames, finds the face in
    ``first_frame`` (or, failing that, in ``next_frames`` in order; or takes
    ``face_box=(x, y, w, h)``) and fits the skin and clothes models and the head ellipse
    in that frame.  ``observe`` is stateful in two documented ways: the head ellipse
    follows the head (``config.track_head``) and MOG2 keeps adapting; call ``learn``
    again to start over.  Everything is NumPy/OpenCV outside jit.
    """

    def __init__(self, config: FrontendConfig = FrontendConfig()):
        if not isinstance(config, FrontendConfig):
            raise TypeError(f"config must be a FrontendConfig, got {type(config).__name__}")
        self.config = config
        self._bg: _Background | None = None
        self._search = _FaceSearch()
        self._learned: _Learned | None = None
        self._head: Ellipse | None = None

    # ------------------------------------------------------------------ learning
    def learn(
        self,
        background_frames,
        first_frame,
        face_box: Box | None = None,
        *,
        next_frames: Iterable[np.ndarray] = (),
    ) -> "Frontend":
        """Learn the background model, find the face (in ``first_frame`` or, failing
        that, in ``next_frames`` in order; or take ``face_box``) and fit the skin and
        clothes models in that frame: :meth:`learn_background`, :meth:`find_face`,
        :meth:`learn_subject` in one call."""
        self.learn_background(background_frames)
        shape = self._bg.shape
        first = check_frame(first_frame, "first_frame", shape)
        if face_box is not None:
            self._search.source = "given"
            return self.learn_subject(first, face_box)
        frames = [first] + [check_frame(f, f"next_frames[{i}]", shape) for i, f in enumerate(next_frames)]
        for fr in frames:
            box = self.find_face(fr)
            if box is not None:
                return self.learn_subject(fr, box, index=self._search.frames - 1)
        raise self.no_face_error(f"{len(frames)} frame(s) (first_frame and {len(frames) - 1} of next_frames)",
                                 "pass more frames as next_frames=..., or pass the face yourself as face_box=(x, y, "
                                 "w, h) (pixels of first_frame)")

    def learn_background(self, background_frames) -> "Frontend":
        """Fit the background model to frames of the empty scene (checked to be still)
        and forget any earlier subject; then :meth:`find_face` / :meth:`learn_subject`."""
        cfg = self.config
        bg_frames = check_background_frames(background_frames)
        if cfg.check_background:
            self._check_background_still(bg_frames)
        bg = make_background_model(cfg)
        bg.learn(bg_frames)
        middle = bg_frames[len(bg_frames) // 2]
        faces = detect_faces(middle, cfg) if cfg.check_background else []
        self._bg = _Background(bg, tuple(bg_frames.shape[1:3]), middle, faces)
        self._search = _FaceSearch()
        self._learned = None
        self._head = None
        return self

    def find_face(self, frame, *, full_resolution=None) -> Box | None:
        """The largest face detected in ``frame`` that lies on the foreground and is
        skin-coloured (a generic prior), in ``frame``'s pixels, or None.  With
        ``full_resolution`` (the same frame before it was downsampled to ``frame``'s
        size) the detector runs on that, where a face has more pixels.  Detections on
        what the background model calls background are false detections on a busy
        background, a face on a poster, or a person who was already in the background
        frames (if such a one is also a face in the background frames and no face is
        found at all, :meth:`no_face_error` says so).  After
        ``config.silhouette_face_after`` frames without one, the skin at the top of the
        silhouette is taken for the face where the detector finds none
        (:func:`~jaxmocap.frontend.colour.silhouette_head_box`); :attr:`face_source` says
        which found it."""
        cfg = self.config
        B = self._background_learned()
        fr = check_frame(frame, "frame", B.shape)
        self._search.frames += 1
        faces = detect_faces(fr, cfg) if full_resolution is None else _scaled_boxes(
            detect_faces(check_frame(full_resolution, "full_resolution"), cfg), full_resolution, fr)
        late = self._search.frames > cfg.silhouette_face_after
        if not faces and not late:
            return None
        foreground = self._foreground(B.model, fr, frame_features(fr, cfg))
        box = self._detected_face(fr, faces, foreground)
        self._search.source = "detector"
        if box is None and late:  # every new edge: the head's outline joined to the trunk
            box = silhouette_head_box(self._foreground(B.model, fr, None, near_too=True), fr, cfg)
            self._search.source = "silhouette"
        return box

    @property
    def face_source(self) -> str | None:
        """What found the face the subject was learned from: "detector" (the Haar
        cascade), "silhouette" (the skin at the top of the silhouette) or "given"."""
        return self._search.source if self._learned is not None else None

    def _detected_face(self, fr, faces, foreground) -> Box | None:
        """The largest detection on the foreground that is skin-coloured and at the top
        of the foreground (not inside the body: :func:`fill_above`), or None."""
        cfg = self.config
        B = self._bg
        for box in faces:
            if self._face_foreground_fraction(box, foreground) < cfg.min_face_foreground:
                self._search.rejected.append(box)
                self._search.in_background += [(box, b) for b in B.faces if _iou(box, b) > 0.5]
            elif skin_prior_fraction(fr, skin_sample_box(box, cfg), cfg) < cfg.face_min_skin_fraction:
                self._search.not_skin.append(box)
            elif fill_above(box, foreground) > cfg.face_max_fill_above:
                self._search.inside_body.append(box)
            else:
                return box
        return None

    def no_face_error(self, searched: str, what_to_do: str) -> FrontendError:
        """The error when :meth:`find_face` found nothing in ``searched``:
        :class:`BackgroundNotEmptyError` when a rejected face was also in the background
        frames, else :class:`NoFaceFoundError`."""
        S = self._search
        if S.in_background:
            box, b = S.in_background[0]
            return BackgroundNotEmptyError(
                f"the face detected at (x, y, w, h) = {box} is also in the 'empty' background frames (at {b}) and "
                "matches the background model: the person was already in the background frames; record them "
                "without the person")
        extra = (f" ({len(S.rejected)} detection(s) lay on the background, e.g. {S.rejected[0]}: false detections, or "
                 "a person standing still in the 'empty' background frames)" if S.rejected else "")
        if S.not_skin:
            extra += f" ({len(S.not_skin)} detection(s) on the foreground were not skin-coloured, e.g. {S.not_skin[0]})"
        if S.inside_body:
            extra += (f" ({len(S.inside_body)} skin-coloured detection(s) lay inside the body, not at its top, e.g. "
                      f"{S.inside_body[0]}: an arm or a hand)")
        return NoFaceFoundError(f"no face found by the Haar face detector in {searched}{extra}; the subject should "
                                f"face the camera in one of them; {what_to_do}")

    def learn_subject(self, frame, face_box: Box, *, index: int = 0) -> "Frontend":
        """Fit the skin and clothes models and the head ellipse in ``frame`` whose face is
        at ``face_box`` (after :meth:`learn_background`); ``index``: which frame it was."""
        cfg = self.config
        B = self._background_learned()
        shape = B.shape
        frame = check_frame(frame, "frame", shape)
        face_box = self._check_face_box(face_box, shape)
        foreground = self._foreground(B.model, frame, frame_features(frame, cfg))
        frac = self._face_foreground_fraction(face_box, foreground)
        if cfg.check_background and frac < cfg.min_face_foreground:
            raise BackgroundNotEmptyError(
                f"only {frac:.0%} of the face box {face_box} differs from the background model (at least "
                f"{cfg.min_face_foreground:.0%} expected): the person was probably already in the 'empty' "
                "background frames (record them without the person), or the face_box is not on the face"
            )
        hsv = cv2.cvtColor(frame, cv2.COLOR_BGR2HSV)
        in_skin_box = box_mask(clip_box(skin_sample_box(face_box, cfg), shape), shape)
        skin = HSGaussian.fit(
            hsv[in_skin_box & foreground][:, :2], min_hue_std=cfg.min_hue_std,
            min_saturation_std=cfg.min_saturation_std, trim_iterations=cfg.colour_trim_iterations, what="skin",
        )
        clothes_box = clip_box(clothes_sample_box(face_box, cfg), shape)
        clothes_px = hsv[box_mask(clothes_box, shape) & foreground][:, :2]
        clothes = HSGaussian.fit(
            clothes_px, min_hue_std=cfg.min_hue_std, min_saturation_std=cfg.min_saturation_std,
            trim_iterations=cfg.colour_trim_iterations, what="clothes (below the face)",
        )
        skin_mask, _ = skin_and_clothes(hsv, foreground, skin, clothes, cfg)
        head = Ellipse.of_inertia(skin_mask & box_mask(face_box, shape)).scaled(cfg.head_ellipse_scale)
        self._check_background_faces(skin)
        self._learned = _Learned(B.model, skin, clothes, head, colour_table(skin, clothes, cfg),
                                 tuple(int(v) for v in face_box), int(index), tuple(shape))
        self._head = head
        return self

    def _background_learned(self) -> "_Background":
        if getattr(self, "_bg", None) is None:
            raise FrontendError("call Frontend.learn_background(background_frames) (or learn) first")
        return self._bg

    def _check_background_faces(self, skin: HSGaussian) -> None:
        """A face detected in the empty scene is a person only if it is a skin-coloured
        blob: skin (by the subject's skin model) inside the box, and clearly less of it
        around the box (the Haar cascade also fires on busy textures, and on a wall or
        wood of skin-like colour the surroundings are as 'skin' as the box)."""
        cfg = self.config
        B = self._bg
        shape = B.shape
        m2 = skin.mahalanobis_sq(cv2.cvtColor(B.middle, cv2.COLOR_BGR2HSV)) < cfg.mahalanobis_sq(cfg.skin_threshold)
        for box in B.faces:
            inside = box_mask(clip_box(skin_sample_box(box, cfg), shape), shape)
            x, y, w, h = box
            around = box_mask(clip_box((x - w // 2, y - h // 2, 2 * w, 2 * h), shape), shape) & \
                ~box_mask(clip_box(box, shape), shape)
            skin_in = float(m2[inside].mean()) if inside.any() else 0.0
            skin_around = float(m2[around].mean()) if around.any() else 0.0
            if skin_in >= cfg.min_face_foreground and skin_around < 0.5 * skin_in:
                raise BackgroundNotEmptyError(
                    f"a skin-coloured face was detected at (x, y, w, h) = {box} in the background frames: they must "
                    "show the empty scene; record them without the person (for a face on a poster, set "
                    "FrontendConfig(check_background=False))"
                )

    def _check_background_still(self, frames: np.ndarray) -> None:
        cfg = self.config
        if len(frames) < 2:
            return
        moving = temporal_grey_std(frames) > cfg.motion_std
        frac = float(moving.mean())
        if frac > cfg.motion_fraction:
            ys, xs = np.nonzero(moving)
            raise BackgroundNotEmptyError(
                f"{frac:.1%} of the pixels of the background frames change over time (grey std > {cfg.motion_std}, "
                f"region x {xs.min()}..{xs.max()}, y {ys.min()}..{ys.max()}): something (a person?) moves in the "
                "'empty' background frames; record them without the person, or raise FrontendConfig.motion_std"
            )

    def _face_foreground_fraction(self, box: Box, foreground: np.ndarray) -> float:
        inside = box_mask(clip_box(skin_sample_box(box, self.config), foreground.shape), foreground.shape)
        return float(foreground[inside].mean()) if inside.any() else 0.0

    @staticmethod
    def _check_face_box(face_box, shape) -> Box:
        try:
            x, y, w, h = (int(v) for v in face_box)
        except (TypeError, ValueError):
            raise FrontendError(f"face_box must be (x, y, w, h) in pixels, got {face_box!r}") from None
        if w <= 0 or h <= 0 or clip_box((x, y, w, h), shape)[2] * clip_box((x, y, w, h), shape)[3] == 0:
            raise FrontendError(f"face_box {face_box} is empty or outside the {shape[1]}x{shape[0]} frame")
        return (x, y, w, h)

    def forget_subject(self) -> "Frontend":
        """Forget the learned subject (its colour models and head), keeping the
        background model and the face search's count: the next frames search for the
        face again (:meth:`find_face`, then :meth:`learn_subject`)."""
        self._learned = None
        self._head = None
        return self

    # ------------------------------------------------------------------ per frame
    @property
    def ready(self) -> bool:
        """Whether the background and the subject are learned (``observe`` works)."""
        return self._learned is not None

    @property
    def background_learned(self) -> bool:
        return self._bg is not None

    @property
    def learned(self) -> _Learned:
        if self._learned is None:
            raise FrontendError("call Frontend.learn(background_frames, first_frame) before observing frames")
        return self._learned

    @property
    def head_ellipse(self) -> Ellipse:
        """The head ellipse (its current position when ``track_head``)."""
        self.learned
        return self._head

    def _foreground(self, bg: BackgroundModel, frame: np.ndarray, f: FrameFeatures | None,
                    near_too: bool = False) -> np.ndarray:
        """The background model's foreground, opened; with ``new_edge_gradient`` the
        new edges on what was flat added (:meth:`GradientChromaModel.new_edges`), those
        next to the foreground found already only with ``near_too``; closed."""
        cfg = self.config
        w = frame.shape[1]
        raw = bg.raw_foreground(frame, f)
        fg = open_close(raw, cfg.scaled_px(cfg.open_px, w), 0)
        if cfg.new_edge_gradient > 0 and hasattr(bg, "new_edges"):
            edges = bg.new_edges(f if f is not None else frame_features(frame, cfg))
            if not near_too:  # they recover a part the model lost (a head before a wall of its
                # colour); next to the foreground they would glue an arm to the trunk
                edges &= ~(cv2.dilate(fg.astype(np.uint8), _NEAR_KERNEL) > 0)
            fg |= edges
        return open_close(fg, 0, cfg.scaled_px(cfg.close_px, w))

    def foreground(self, frame) -> np.ndarray:
        """The silhouette (after opening and closing), bool (H, W); needs only the
        background (:meth:`learn_background`)."""
        B = self._background_learned()
        frame = check_frame(frame, shape=B.shape)
        return self._foreground(B.model, frame, None)  # features only where the method needs them

    def process(self, frame) -> FrontendResult:
        """One frame -> labels, silhouette, edges and distance map (NumPy)."""
        L = self.learned
        cfg = self.config
        frame = check_frame(frame, shape=L.shape)
        f = frame_features(frame, cfg)
        fg = self._foreground(L.background, frame, f)
        hsv = cv2.cvtColor(frame, cv2.COLOR_BGR2HSV)
        skin, clothes = skin_and_clothes_from_table(hsv, fg, L.colour_table)
        head = self._head
        if cfg.track_head:
            head = self._track_head(skin, head)
        in_head = head.mask(fg.shape)
        labels = compose_labels(skin & in_head, skin & ~in_head, clothes, fg, cfg)
        edges = silhouette_edges(f.gx, f.gy, fg, cfg)
        return FrontendResult(labels, fg, edges, distance_map(edges))

    def _track_head(self, skin: np.ndarray, head: Ellipse) -> Ellipse:
        window = skin & head.scaled(self.config.head_search_scale).mask(skin.shape)
        m = cv2.moments(window.astype(np.uint8), binaryImage=True)
        # Too few skin pixels (head turned away, occluded): keep the last position.
        if m["m00"] >= 0.25 * np.pi * head.axes[0] * head.axes[1]:
            head = head.moved_to((m["m10"] / m["m00"], m["m01"] / m["m00"]))
            self._head = head
        return head

    def observe(self, frame) -> Observation:
        """One BGR frame -> :class:`Observation` (labels, edge_distance_px, foreground)."""
        return self.process(frame).observation()
