"""``jaxmocap.track``: frames in, a 3-D pose per frame out.

Pipeline per frame (thesis 3.2): image front end (background subtraction, three-class
segmentation, edge distance map) -> one step of a tracker
(:mod:`jaxmocap.trackers`: the single-hypothesis registration or the particle filter).
The first frame is calibrated (:mod:`jaxmocap.calibrate`) unless an initial pose is given.

:class:`Session` is that per-frame pipeline, fed one frame at a time: :func:`track`
loops it over a sequence, and ``jaxmocap track`` over files and live cameras alike.

Frames larger than the working resolution are downsampled for the front end and the
rasterizer (``TrackerConfig.working_size``); joints always come back in the given
camera's frame, in mm (the camera frame does not depend on the resolution).
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Sequence as Seq

import cv2
import numpy as np

from .body import JOINT_NAMES, N_ANGLES
from .calibrate import CalibrationConfig
from .camera import Camera, working_camera
from .evaluate import Errors, MistrackCriteria, joint_errors
from .filter import ParticleFilterConfig
from .frontend import FrontendConfig
from .lifting import DEPTH_JOINTS, DepthLifter, DepthLiftingConfig, lift_pose_and_spread
from .mesh import BodyModel, default_model
from .observation import Observation
from .register import RegistrationConfig
from .render.config import RenderConfig
from .trackers import FrameEstimate, make_tracker
from .trackers.base import frame_estimate

_DEPTH_JOINT_IDX = [JOINT_NAMES.index(j) for j in DEPTH_JOINTS]


def check_output_smoothing(s, what: str = "output_smoothing") -> None:
    """Raise ValueError unless ``s`` is a number in [0, 1) (0: no smoothing)."""
    if isinstance(s, bool) or not isinstance(s, (int, float)) or not 0.0 <= s < 1.0:
        raise ValueError(f"{what} must be a number in [0, 1) (0: no smoothing), got {s!r}")


def check_offline_smoothing(s, what: str = "offline_smoothing_frames") -> None:
    """Raise ValueError unless ``s`` is a finite number of frames >= 0 (0: the causal
    output smoothing)."""
    if isinstance(s, bool) or not isinstance(s, (int, float)) or not (math.isfinite(s) and s >= 0):
        raise ValueError(f"{what} must be a number of frames >= 0 (0: the causal output_smoothing), got {s!r}")


@dataclasses.dataclass(frozen=True)
class TrackerConfig:
    """Which tracker and its settings (thesis defaults).

    ``registration``: the single-hypothesis two-step registration (used when
    ``particle_filter`` is None; its translation box also bounds the filter's).  ``particle_filter``: track with the particle filter
    of thesis chapter 4 and its heuristics instead.  ``working_size``:
    (width, height) the front end and rasterizer work at; larger frames are
    downsampled (None: the frames' own size).  ``time_budget_ms``: if set, the region
    and edge iteration counts come from the iteration-allocation curve
    (:mod:`jaxmocap.allocation`) for this per-frame budget.  ``calibrate``: fit the
    translation, pose and shape to the first frame when no initial pose is given, with
    the settings of ``calibration`` (:class:`~jaxmocap.calibrate.CalibrationConfig`).
    ``frontend``: the image front end's settings; ``render``: how poses are rendered
    and scored; ``mistrack``: when a frame counts as mistracked in the errors.
    ``depth_lifting``: each frame's estimate has its elbows' and wrists' depths mixed
    with those learned from motion capture for their image positions
    (:mod:`jaxmocap.lifting`; None: the tracker's estimates as they are).
    ``output_smoothing``: the pose reported for each frame is the exponential smoothing
    of those estimates (see the field).
    """

    registration: RegistrationConfig = dataclasses.field(default_factory=RegistrationConfig)
    particle_filter: ParticleFilterConfig | None = None
    working_size: tuple[int, int] | None = (160, 120)
    time_budget_ms: float | None = None
    calibrate: bool = True
    calibration: CalibrationConfig = dataclasses.field(default_factory=CalibrationConfig)
    frontend: FrontendConfig = dataclasses.field(default_factory=FrontendConfig)
    #: frames searched for a face (the subject facing the camera) before tracking starts
    #: on the first frame that shows one (3 s at 25 fps); the frames before it are not
    #: tracked (``Track.frame_index``)
    start_search_frames: int = 75
    render: RenderConfig = dataclasses.field(default_factory=RenderConfig)
    mistrack: MistrackCriteria = dataclasses.field(default_factory=MistrackCriteria)
    #: the learned depth of the arms mixed into every frame's estimate, an output stage
    #: (an extension, :func:`jaxmocap.lifting.lift_pose`): the tracker itself goes on from
    #: its own estimates; the smoothings below smooth the lifted ones.  None: off
    depth_lifting: DepthLiftingConfig | None = dataclasses.field(default_factory=DepthLiftingConfig)
    #: causal smoothing of the reported pose (an extension, for live avatars): each
    #: frame's output angles and translation are ``(1 - s) x`` the tracker's estimate
    #: ``+ s x`` the previous frame's output, the joints by forward kinematics (the
    #: residuals stay the estimate's); the tracker itself goes on from its own estimates,
    #: so tracking is unchanged.  0 = the estimates as they are.  At 25 fps, 0.5 is a
    #: first-order low-pass of about 4 Hz.  Chosen on the development set's validation
    #: clips, the smallest of those tried that keeps the arms' jitter within 1.5 times the
    #: truth's (experiments/README.md, "Output smoothing")
    output_smoothing: float = 0.5
    #: zero-phase smoothing of a whole tracked sequence (an extension, for offline
    #: work): :func:`track`, which has every frame, reports the tracker's estimates
    #: smoothed by a local line fitted with Gaussian weights of this standard deviation
    #: in frames (:func:`jaxmocap.smooth.local_linear`) in place of the causal
    #: ``output_smoothing``, which stays what a :class:`Session` reports frame by frame
    #: (live avatars, the command line's streams).  0 = the causal output.  1 frame
    #: chosen on the development set's validation clips (the registration's estimates,
    #: first 60 frames: root-relative error 163.1 mm, jitter 1.06x the truth's, against
    #: 168.4 mm and 1.36x with the causal 0.5; sigma 0.5 / 1.5 / 2 / 3 frames 163.5 /
    #: 163.2 / 163.7 / 165.5 mm), the least error of those tried (experiments/README.md,
    #: "Offline smoothing")
    offline_smoothing_frames: float = 1.0
    #: 2-D keypoints of the shoulders, elbows and wrists from the arm keypoint network
    #: (an extension, :mod:`jaxmocap.armnet`: read from the front end's label map, the
    #: costs' own input) for every frame given no detector's keypoints; the trackers add
    #: them through their keypoint term (``RegistrationConfig.keypoint_weight``, whose
    #: 3.0 and scale 8 px were again the best of those tried with them, on the
    #: development set's validation clips, first 60 frames: 127.0 mm against 155.3
    #: without the network, 135.1 at scale 4 px; weight 1 / 3 / 6 with an earlier fit
    #: 139.3 / 126.3 / 132.7 mm; experiments/README.md, "Arm keypoints from the
    #: segmentation").  Its depths of the elbows and wrists go to the depth lifting of
    #: every frame (``DepthLiftingConfig.network_weight``), a detector's keypoints given
    #: or not.  False: the silhouette costs alone, as in the thesis
    arm_keypoints: bool = True
    #: the arm keypoint network's file (``experiments/fit_armnet.py``'s output); None:
    #: the shipped one, ``jaxmocap/data/armnet.npz``
    arm_network: str | None = None
    progress: bool = True

    def __post_init__(self):
        check_output_smoothing(self.output_smoothing, "TrackerConfig.output_smoothing")
        check_offline_smoothing(self.offline_smoothing_frames, "TrackerConfig.offline_smoothing_frames")
        if self.arm_network is not None and not Path(self.arm_network).is_file():
            raise ValueError(f"TrackerConfig.arm_network: no file {self.arm_network} (give a network made by "
                             "experiments/fit_armnet.py, or None for the shipped one)")

    def resolved_registration(self) -> RegistrationConfig:
        """The registration settings with ``time_budget_ms`` turned into iteration counts
        (the iteration-allocation curve, :mod:`jaxmocap.allocation`)."""
        if self.time_budget_ms is None:
            return self.registration
        from .allocation import AllocationCurve

        return AllocationCurve.load_default().config_for_budget(self.time_budget_ms, self.registration)


@dataclasses.dataclass
class Track:
    """The tracked motion.  ``angles`` (T, 20) rad in Table 2-1 order,
    ``translation`` (T, 3) mm, ``joints`` (T, 9, 3) mm camera frame
    (``joint_names``), per-frame residuals ``region_residual`` (F) and
    ``edge_residual`` (D_C, px at the working resolution), ``seconds`` per frame."""

    angles: np.ndarray
    translation: np.ndarray
    joints: np.ndarray
    region_residual: np.ndarray
    edge_residual: np.ndarray
    seconds: np.ndarray
    shape: np.ndarray
    camera: Camera
    joint_names: tuple[str, ...] = JOINT_NAMES
    config: TrackerConfig | None = None
    calibration: dict | None = None
    #: (T,) the input frame of each row (tracking starts at the first frame with a face)
    frame_index: np.ndarray | None = None
    #: (T, J, 3, 3) mm^2: each joint centre's covariance over the particles (the particle
    #: filter's per-joint uncertainty), None from the single-hypothesis tracker
    joints_cov_mm2: np.ndarray | None = None
    #: (T, J) mm: each joint's depth uncertainty relative to the shoulders' midpoint, from
    #: the depth lifting (from the spread of the depths that the training frames nearest
    #: the frame's image take, ``DepthLiftingConfig.depth_sd_mm``: about one standard
    #: deviation of the reported depth's error); NaN for the joints it does not lift (all
    #: but the elbows and wrists), None with the lifting off
    depth_sd_mm: np.ndarray | None = None

    def __post_init__(self):
        if self.frame_index is None:
            self.frame_index = np.arange(len(self.angles))

    @staticmethod
    def from_estimates(estimates: Seq[FrameEstimate], *, shape, camera: Camera, config=None,
                       calibration=None, frame_index=None) -> "Track":
        """The Track of per-frame estimates (any number, zero included)."""
        T = len(estimates)
        col = lambda name, shp: np.array([getattr(e, name) for e in estimates], np.float64).reshape((T,) + shp)  # noqa: E731
        J = len(JOINT_NAMES)
        cov = (col("joints_cov_mm2", (J, 3, 3)) if T and all(e.joints_cov_mm2 is not None for e in estimates)
               else None)
        sd = col("depth_sd_mm", (J,)) if T and all(e.depth_sd_mm is not None for e in estimates) else None
        return Track(angles=col("angles", (N_ANGLES,)), translation=col("translation", (3,)),
                     joints=col("joints_cam_mm", (len(JOINT_NAMES), 3)), region_residual=col("region_residual", ()),
                     edge_residual=col("edge_residual", ()), seconds=col("seconds", ()), shape=np.asarray(shape),
                     camera=camera, config=config, calibration=calibration,
                     frame_index=None if frame_index is None else np.asarray(frame_index, np.int64),
                     joints_cov_mm2=cov, depth_sd_mm=sd)

    @property
    def joints_std_mm(self) -> np.ndarray | None:
        """(T, J, 3) mm: the per-axis standard deviation of each joint over the particles
        (the square roots of :attr:`joints_cov_mm2`'s diagonals), None without it."""
        if self.joints_cov_mm2 is None:
            return None
        return np.sqrt(np.clip(np.diagonal(self.joints_cov_mm2, axis1=-2, axis2=-1), 0.0, None))

    @property
    def n_frames(self) -> int:
        return int(self.angles.shape[0])

    @property
    def fps(self) -> float:
        s = np.asarray(self.seconds)
        return float(len(s) / s.sum()) if len(s) and s.sum() > 0 else float("nan")

    def errors(self, sequence) -> Errors:
        """Errors against a synthetic sequence's ground truth (thesis 3.16-3.18)."""
        if sequence.joints is None:
            raise ValueError("the sequence has no ground-truth joints")
        crit = self.config.mistrack if self.config else MistrackCriteria()
        return joint_errors(
            self.joints, sequence.joints[self.frame_index], sequence.camera, est_names=self.joint_names,
            true_names=sequence.joint_names or JOINT_NAMES, region_residual=self.region_residual,
            edge_residual=self.edge_residual, criteria=crit,
        )


class TrackingError(RuntimeError):
    """Tracking stopped at frame ``frame``; ``partial`` holds the Track of the frames
    before it; ``interrupted`` is True for Ctrl-C."""

    def __init__(self, message: str, partial: Track | None, frame: int | None = None, interrupted: bool = False):
        super().__init__(message)
        self.partial = partial
        self.frame = frame
        self.interrupted = interrupted


def check_frames(frames, camera: Camera | None = None, what: str = "frames") -> np.ndarray:
    """Frames as (T, H, W, 3) uint8 BGR, with clear errors for what is not."""
    if frames is None:
        raise ValueError(f"no {what} given")
    if isinstance(frames, np.ndarray) and frames.ndim == 3 and frames.shape[-1] == 3:
        frames = frames[None]
    arr = [np.asarray(f) for f in frames] if not isinstance(frames, np.ndarray) else frames
    if len(arr) == 0:
        raise ValueError(f"{what}: zero frames")
    shapes = {np.asarray(f).shape for f in arr}
    if len(shapes) != 1:
        raise ValueError(f"{what}: frames of different sizes {sorted(shapes)}; resize them to one size")
    (shp,) = shapes
    if len(shp) == 2 or (len(shp) == 3 and shp[-1] == 1):
        raise ValueError(f"{what}: grey frames of shape {shp}; the colour models need BGR colour frames")
    if len(shp) != 3 or shp[-1] != 3:
        raise ValueError(f"{what}: expected BGR frames (H, W, 3), got {shp}")
    out = np.asarray(arr)
    if out.dtype != np.uint8:
        if np.issubdtype(out.dtype, np.floating) and not np.isfinite(out).all():
            raise ValueError(f"{what}: frames contain NaN or inf")
        raise ValueError(f"{what}: expected uint8 frames as OpenCV reads them, got {out.dtype}")
    if camera is not None and (shp[1], shp[0]) != (camera.width, camera.height):
        raise ValueError(
            f"{what}: frames are {shp[1]}x{shp[0]} but the camera is {camera.width}x{camera.height}; "
            "pass the camera of these frames (Camera.scaled can resample one)"
        )
    return out


def resize_to(image: np.ndarray, camera: Camera) -> np.ndarray:
    """``image`` (H, W, 3) at ``camera``'s size (area interpolation; unchanged if it is)."""
    if image.shape[1] == camera.width and image.shape[0] == camera.height:
        return image
    return cv2.resize(image, (camera.width, camera.height), interpolation=cv2.INTER_AREA)


class Session:
    """The per-frame pipeline (front end -> tracker step) of one tracked sequence, fed
    one frame at a time: :meth:`push` takes a BGR frame at ``camera``'s size,
    :meth:`push_observation` an observation at the working resolution (bypassing the
    front end).

    The front end learns the background from ``background`` (unless a learned
    ``frontend`` is given), then searches each frame for the subject's face, at the
    frame's own resolution, before anything is downsampled: tracking starts on the first
    frame that shows one (the subject facing the camera; calibrated there unless
    ``initial_pose`` is given: that pose is the first frame's, so where the detector
    finds no face in the first frame the posed head's projection is taken for it, and
    tracking starts there), and the frames before it give no estimate
    (:meth:`push` returns None; so do the frames where the subject's colours cannot be
    sampled or the calibration finds no head: the next frame is tried).  When none of
    the first ``TrackerConfig.start_search_frames`` frames can start, :meth:`push`
    raises :class:`jaxmocap.frontend.NoFaceFoundError` (or the last problem).
    :meth:`track` is the Track of the frames tracked so far (``frame_index``: their
    numbers among the frames pushed).
    Raises what the front end or the tracker raise; the frames tracked before stay in
    :meth:`track`.
    """

    def __init__(self, *, camera: Camera, background=None, config: TrackerConfig | None = None,
                 initial_pose=None, shape=None, model: BodyModel | None = None, frontend=None):
        self.config = config or TrackerConfig()
        self.camera = camera
        self.working_camera = working_camera(camera, self.config.working_size)
        self.model = model or default_model()
        self.tracker = make_tracker(self.config, self.model)
        self.frontend = frontend
        self._background = background
        self._start = (initial_pose, shape)
        self.state = None
        self.estimates: list[FrameEstimate] = []  # as reported (output_smoothing)
        self.raw_estimates: list[FrameEstimate] = []  # the tracker's own (depth-lifted), before output_smoothing
        self.frame_index: list[int] = []
        self.pushed = 0  # frames pushed so far
        self._start_problem: str | None = None  # why the last frame tried could not start
        self._keypointed = False  # keypoints were given with a frame
        self._lifter = None if self.config.depth_lifting is None else DepthLifter.load_default()
        self._arm_keypoints = None
        if self.config.arm_keypoints:
            from .armnet import ArmKeypoints

            self._arm_keypoints = ArmKeypoints(self.config.arm_network)

    def push(self, image, keypoints=None) -> FrameEstimate | None:
        """Track one BGR uint8 frame (H, W, 3) of ``camera``'s size (None: still
        waiting for a frame with the subject's face, or one the calibration can start on).

        ``keypoints``: a 2-D detector's (K, 3) (x px, y px, confidence) of
        :data:`jaxmocap.keypoints.KEYPOINT_JOINTS` in this frame, at ``camera``'s size
        (the trackers add their term, ``RegistrationConfig.keypoint_weight``).  Once a
        session has had keypoints, a frame without them counts as one where the
        detector found nothing (confidence 0), so that the compiled step stays the same."""
        t0 = time.perf_counter()
        full = check_frames(image, self.camera)[0]
        if keypoints is not None:
            from .keypoints import check_keypoints

            keypoints = check_keypoints(keypoints, what=f"keypoints of frame {self.pushed}")[0]
        work = resize_to(full, self.working_camera)
        self.pushed += 1
        if self.frontend is None or not self.frontend.ready:
            if not self._start_frontend(full, work):
                return None
        return self._step(self._with_keypoints(self.frontend.observe(work), keypoints), t0)

    def _with_keypoints(self, observation: Observation, keypoints) -> Observation:
        """The observation with the frame's keypoints moved to the working resolution."""
        from .keypoints import KEYPOINT_JOINTS, scale_keypoints

        if keypoints is None and not self._keypointed:
            return observation
        if keypoints is None:
            keypoints = np.zeros((len(KEYPOINT_JOINTS), 3), np.float32)
        self._keypointed = True
        return observation.with_keypoints(scale_keypoints(keypoints, self.camera.size, self.working_camera.size))

    def _start_frontend(self, full: np.ndarray, work: np.ndarray) -> bool:
        """Search this frame for the face (learning the background first); learn the
        subject where one is found."""
        from .frontend import Frontend, FrontendError

        if self.frontend is None:
            bg = self._background
            if bg is not None:
                bg = np.stack([resize_to(b, self.working_camera) for b in check_frames(bg, self.camera, "background")])
            self.frontend = Frontend(self.config.frontend).learn_background(bg)
        box = self.frontend.find_face(work, full_resolution=None if full is work else full)
        if box is None and self._start[0] is not None and self.pushed == 1:
            # the initial pose is the first frame's: its head's projection is the face box
            # (the subject need not face the camera, nor the detector find her)
            box = self._posed_head_box()
        if box is not None:
            try:
                self.frontend.learn_subject(work, box, index=self.pushed - 1)
                return True
            except FrontendError as e:  # too few skin or clothes pixels there: try the next frame
                self._start_problem = str(e)
        self._give_up_starting()
        return False

    def _posed_head_box(self):
        """(x, y, w, h) at the working size: the bounding box of the initial pose's head
        as the model renders it, or None where it is not in view."""
        from .body import default_shape
        from .trackers.particle import part_map

        angles, translation = self._start[0]
        shape = default_shape() if self._start[1] is None else self._start[1]
        try:
            parts = part_map(np.asarray(angles, np.float32), np.asarray(translation, np.float32), self.model,
                             self.working_camera, np.asarray(shape, np.float32))
        except Exception:  # an invalid pose is reported by the tracker's init
            return None
        ys, xs = np.nonzero(parts == 2)
        if len(xs) < 4:
            return None
        return int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)

    def _give_up_starting(self) -> None:
        """Raise when none of the first ``start_search_frames`` frames could start."""
        n = self.config.start_search_frames
        if self.pushed < n:
            return
        if self._start_problem is not None:
            from .frontend import FrontendError

            raise FrontendError(f"tracking could not start in the first {self.pushed} frames "
                                f"(TrackerConfig.start_search_frames = {n}); the last problem: {self._start_problem}")
        raise self.frontend.no_face_error(
            f"the first {self.pushed} frames", "tracking starts on the first frame where the subject faces the camera "
            f"(TrackerConfig.start_search_frames = {n}); check the lighting and that the face is in view and not too "
            "small")

    def push_observation(self, observation: Observation) -> FrameEstimate:
        """Track one frame given as an observation at the working resolution."""
        self.pushed += 1
        return self._step(observation, time.perf_counter())

    def _step(self, observation, t0: float) -> FrameEstimate | None:
        arm_depths = None  # the network's, where the output stage mixes them in
        lifting = self.config.depth_lifting
        wants_depths = lifting is not None and bool(lifting.network_weight)
        if self._arm_keypoints is not None and (observation.keypoints is None or wants_depths):
            reading = self._arm_keypoints.read(observation)
            arm_depths = reading.depths if wants_depths else None
            if observation.keypoints is None:
                observation = observation.with_keypoints(reading.keypoints)
        if self.state is None:
            from .calibrate import CalibrationError

            initial_pose, shape = self._start
            try:
                self.state = self.tracker.init(observation, camera=self.working_camera, initial_pose=initial_pose,
                                               shape=shape)
            except CalibrationError as e:  # no head in this frame's segmentation: try the next frame
                if self.frontend is None or self.pushed >= self.config.start_search_frames:
                    raise
                self._start_problem = str(e)
                if self.frontend.face_source == "silhouette":
                    # the head guessed from the silhouette was not one (hands above the
                    # head, a shoulder): search the next frame for the face again
                    self.frontend.forget_subject()
                return None
        self.state, est = self.tracker.step(self.state, observation)
        est = self._lifted(est, arm_depths)
        seconds = time.perf_counter() - t0
        self.raw_estimates.append(est._replace(seconds=seconds))
        est = self._smoothed(est)._replace(seconds=seconds)
        self.estimates.append(est)
        self.frame_index.append(self.pushed - 1)
        return est

    def _lifted(self, est: FrameEstimate, observed_depths=None) -> FrameEstimate:
        """The estimate with ``config.depth_lifting`` applied, ``observed_depths`` (4,)
        the arm keypoint network's depths of the frame or None (the residuals and the
        filter's joint covariance stay the tracker's)."""
        c = self.config.depth_lifting
        if c is None or not (c.weight or observed_depths is not None):
            return est
        a, spread_mm = lift_pose_and_spread(self._lifter, est.angles, est.translation, self.state.shape, c.weight,
                                            proportions=self.model.key[0], neighbours=c.neighbours,
                                            observed_depths=observed_depths, observed_weight=c.network_weight)
        out = frame_estimate(self.model.key, a, est.translation, self.state.shape, est.region_residual,
                             est.edge_residual)
        sd = np.full(len(JOINT_NAMES), np.nan)
        sd[_DEPTH_JOINT_IDX] = c.depth_sd_mm(spread_mm)
        return out._replace(joints_cov_mm2=est.joints_cov_mm2, depth_sd_mm=sd)

    def _smoothed(self, est: FrameEstimate) -> FrameEstimate:
        """The reported estimate: ``config.output_smoothing`` of the previous output
        mixed into this one (angles, translation; the joints by forward kinematics)."""
        s = self.config.output_smoothing
        if not s or not self.estimates:
            return est
        prev = self.estimates[-1]
        a = (1.0 - s) * np.asarray(est.angles) + s * np.asarray(prev.angles)
        t = (1.0 - s) * np.asarray(est.translation) + s * np.asarray(prev.translation)
        out = frame_estimate(self.model.key, a, t, self.state.shape, est.region_residual, est.edge_residual)
        return out._replace(joints_cov_mm2=est.joints_cov_mm2, depth_sd_mm=est.depth_sd_mm)

    @property
    def shape(self) -> np.ndarray | None:
        return None if self.state is None else np.asarray(self.state.shape)

    @property
    def calibration(self) -> dict | None:
        return None if self.state is None else self.state.calibration

    def track(self, offline_smoothing_frames: float = 0.0) -> Track:
        """The frames tracked so far (``config`` shows the iteration counts used): as
        reported frame by frame, or with ``offline_smoothing_frames`` > 0 the tracker's
        own estimates smoothed over the whole sequence
        (:func:`jaxmocap.smooth.smooth_track_offline`)."""
        shape = self.shape if self.shape is not None else np.ones((8, 3))
        config = dataclasses.replace(self.config, registration=self.config.resolved_registration())
        estimates = self.raw_estimates if offline_smoothing_frames else self.estimates
        tracked = Track.from_estimates(estimates, shape=shape, camera=self.camera, config=config,
                                       calibration=self.calibration, frame_index=self.frame_index)
        if not offline_smoothing_frames:
            return tracked
        from .smooth import smooth_track_offline

        return smooth_track_offline(tracked, offline_smoothing_frames, model=self.model)


def track(
    frames,
    *,
    camera: Camera,
    background=None,
    config: TrackerConfig | None = None,
    initial_pose: tuple | None = None,
    shape=None,
    model: BodyModel | None = None,
    observations: Seq[Observation] | None = None,
    frontend=None,
    keypoints=None,
) -> Track:
    """Track an upper body through ``frames`` (BGR uint8, as OpenCV reads them).

    ``background``: frames of the empty scene (for background subtraction).
    ``initial_pose``: (angles (20,) rad, translation (3,) mm) of the first frame; when
    None the first frame is calibrated (needs the subject facing the camera, nothing
    occluded).  ``shape``: known (8, 3) shape scales (skips shape calibration).
    ``observations``: precomputed per-frame observations at the working resolution
    (bypasses the front end, e.g. ideal ones from true class maps); ``frontend``: a
    learned :class:`jaxmocap.Frontend` to use instead of learning one.  ``keypoints``:
    a 2-D detector's (T, K, 3) (x px, y px, confidence) of
    :data:`jaxmocap.keypoints.KEYPOINT_JOINTS` at the frames' size, for example
    :func:`jaxmocap.keypoints.from_mediapipe` of MediaPipe Pose's landmarks; the
    trackers add their reprojection term to the costs (:mod:`jaxmocap.keypoints`).
    The poses returned are the tracker's estimates smoothed over the whole sequence
    (``config.offline_smoothing_frames``; 0: the causal ``output_smoothing`` a
    :class:`Session` reports frame by frame); the residuals are the estimates' own.
    Raises :class:`TrackingError` (``partial``: the frames tracked before) when a later
    frame fails or on Ctrl-C; what fails at the first frame (no face, the calibration,
    bad settings) is raised as it is.
    """
    config = config or TrackerConfig()
    frames = check_frames(frames, camera)
    T = len(frames)
    if observations is not None and len(observations) < T:
        raise ValueError(f"{len(observations)} observations for {T} frames")
    if keypoints is not None:
        if observations is not None:
            raise ValueError("keypoints= goes with frames through the front end; with observations= give each "
                             "Observation its keypoints (Observation.with_keypoints) at the working resolution")
        from .keypoints import check_keypoints

        keypoints = check_keypoints(keypoints, T)
    session = Session(camera=camera, background=background, config=config, initial_pose=initial_pose, shape=shape,
                      model=model, frontend=frontend)
    it = range(T)
    if config.progress and T > 1:
        from tqdm.auto import tqdm

        it = tqdm(it, desc="tracking", unit="frame", leave=False)
    smoothing = config.offline_smoothing_frames
    for i in it:
        try:
            if observations is None:
                session.push(frames[i], None if keypoints is None else keypoints[i])
            else:
                session.push_observation(observations[i])
        except KeyboardInterrupt:
            raise TrackingError(f"interrupted at frame {i}; {i} frames tracked", session.track(smoothing), i,
                                True) from None
        except FloatingPointError:
            raise TrackingError(f"registration of frame {i} produced NaN; {i} frames tracked are in .partial",
                                session.track(smoothing), i) from None
        except Exception as e:  # keep what was tracked
            if not session.estimates:
                raise  # the first frame (front end, calibration, bad settings): nothing was tracked
            raise TrackingError(f"tracking failed at frame {i} ({type(e).__name__}: {e}); "
                                f"{i} frames tracked are in .partial", session.track(smoothing), i) from e
    return session.track(smoothing)
