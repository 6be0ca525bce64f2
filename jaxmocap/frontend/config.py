"""Configuration of the image front end (thesis 2.4.4.1, 3.4, 3.5.1) and its errors."""

from __future__ import annotations

import dataclasses
import enum
import math


class BackgroundMethod(enum.Enum):
    """Which background subtraction :class:`~jaxmocap.frontend.Frontend` uses."""

    #: Thesis 3.4: per-pixel Gaussians of the Deriche gradient orientation and of (Cr, Cb).
    GRADIENT_CHROMA = "gradient_chroma"
    #: The thesis's naive comparison: |RGB - mean background| thresholded.
    RGB_DIFFERENCE = "rgb_difference"
    #: The thesis's adaptive comparison: Zivkovic's GMM (cv2.createBackgroundSubtractorMOG2).
    MOG2 = "mog2"


class Unmatched(enum.Enum):
    """What becomes of a foreground pixel that passes neither colour threshold."""

    #: The nearer colour class (smaller Mahalanobis distance): every silhouette pixel
    #: gets a class, so the segmented classes cover the silhouette.
    NEAREST = "nearest"
    #: Label 0 (unclassified); it stays in ``Observation.foreground``.
    BACKGROUND = "background"


class FrontendError(ValueError):
    """Bad input to the image front end."""


class NoFaceFoundError(FrontendError):
    """The face detector found no face in any of the frames it was given."""


class BackgroundNotEmptyError(FrontendError):
    """The 'empty scene' frames given to learn the background contain a person."""


@dataclasses.dataclass(frozen=True)
class FrontendConfig:
    """Settings of the front end.  Sizes in pixels are given for a 160-pixel-wide frame
    (the thesis's webcam) and scaled with the frame width (:meth:`scaled_px`).

    Background model (3.4)
      ``background_method``.  ``deriche_alpha``: the Deriche filter's sharpness (1/px;
      the thesis gives no value; 1.0 is Deriche's usual choice, a smoothing of about
      1.8 px rms; kept per pixel, not scaled, so that a bigger frame sees finer edges);
      ``deriche_tol``: truncation of the FIR version of the recursive filter.

      The probability of each feature is its Gaussian scaled to 1 at the mean,
      ``exp(-m^2/2)`` for a Mahalanobis distance ``m`` (the pdfs' normalising constants
      differ in units between the 1-D orientation and the 2-D chrominance, so their raw
      maximum would compare unlike things); a pixel is foreground where
      ``p_b = max(p_theta, p_C) < background_threshold`` (default 0.01: both features
      more than 3.03 standard deviations away).

      Weak gradients: ``min_gradient`` (grey levels / px, ramp-normalised; a step of 9
      levels peaks at 2; pixel noise of std 2 gives a gradient noise of 0.14 per
      component at alpha 1).  Below it an orientation is noise, so orientation is used
      only where both the background's mean gradient and the frame's gradient are at
      least this strong and the background's orientation is consistent (standard
      deviation at most ``max_orientation_std_rad``: a wide orientation Gaussian would
      call any orientation background).  Elsewhere orientation gives no evidence of
      background and the chrominance decides (a background edge that vanished, or a
      new edge, is no evidence of background either).

      ``min_orientation_std_rad`` and ``min_chroma_std`` (levels) floor the per-pixel
      standard deviations (noise-free or few background frames would give zero
      variance).  The chroma floor of 4 levels is about a webcam's chroma noise after
      compression and also absorbs mild colour shifts of the light; it trades recall
      for robustness: on the sunlight sequence of ``experiments/illumination.py``
      floors of 2 / 3 / 4 / 5 levels gave a precision after the change of
      0.43 / 0.64 / 0.94 / 0.99 and a recall before it of 0.94 / 0.92 / 0.90 / 0.89
      (the script prints this sweep).

      New edges (not in the thesis): where the empty scene is flat, orientation gives no
      evidence and chrominance alone decides, so a skin-coloured face in front of a wall
      of skin-like colour, or a grey shirt in front of a grey wall, vanishes.  Thin edges
      (Canny on the frame's Deriche gradient, hysteresis at half and all of
      ``new_edge_gradient``, grey levels / px) where the empty scene's mean gradient is
      below ``min_gradient``, and more than 2 px from the foreground found already (they
      recover a part the model lost; next to the foreground they would glue an arm to
      the trunk; the face search without the detector takes them all, so that a head's
      outline joins the trunk), are added to the opened foreground before it is closed
      (0: off).
      Chosen on the development set's validation clips
      (``experiments/background_edges.py``, foreground IoU at 160x120: 0.761 off, 0.797
      at 3, 0.792 at 5; the GRETA-style four 0.907 off, 0.917 at 3; the sunlight
      sequence's precision / recall before the change 0.996 / 0.927 off, 0.994 / 0.936
      at 3, after it 0.931 / 0.954 off, 0.900 / 0.958 at 3: the sunlit patch's outline).

      Luminance (not in the thesis): the chrominance ignores brightness, so a grey shirt
      before a grey wall matches the wall and, where the wall is flat, vanishes (the
      thesis's model called a quarter of the development set's true arm pixels and a sixth
      of its clothes pixels background). With ``luminance_threshold`` > 0 a chrominance
      match counts only where the log ratio of the frame's luminance (Y + 4) to the empty
      scene's mean, minus the light's local gain, is within the threshold; an orientation
      match counts as before. The gain is the median log ratio of the background, then
      twice its normalised convolution with a Gaussian of ``luminance_gain_sigma_px`` (at
      160 px; on a grid about sigma / 5 coarser) over the pixels matched by orientation
      and the chrominance matches whose brightness held
      (:meth:`GradientChromaModel.luminance_changed`), so that a light switched on or an
      exposure change moves the gain instead of the foreground. Chosen with
      ``experiments/segmentation_devset.py`` and ``experiments/illumination.py``: on the
      validation clips at 160x120 (IoU of head / arms / silhouette) 0.545 / 0.546 / 0.797
      off, 0.623 / 0.605 / 0.844 at 0.2, 0.627 / 0.618 / 0.870 at 0.15, 0.690 / 0.700 /
      0.891 at 0.1; the sunlight sequence's precision after the change 0.904 off, 0.904 /
      0.873 / 0.748 at 0.2 / 0.15 / 0.1, its recall before it 0.922 off, 0.952 at 0.2. 0.2
      is the smallest threshold tried that keeps the precision under the light change. A
      shadow the subject casts on a flat wall, darker than exp(-0.2) = 0.82 of it, becomes
      foreground; set 0 for the thesis's model.

      ``rgb_threshold`` (levels, largest channel difference) for the naive method.
      ``mog2_*``: OpenCV's MOG2 settings (its defaults for history, variance threshold
      and shadow detection; shadows count as background) and the learning rate used in
      ``observe`` (MOG2 keeps adapting): 0.001 per frame, because OpenCV's automatic
      rate (-1: 1/frames seen) absorbs a person standing still within a few dozen
      frames (recall 0.12 on the synthetic sequence before its light change).
      ``open_px`` / ``close_px``: the opening then closing of every method's mask.

    Colour models (2.4.4.1)
      The Haar face detector runs on the frame upscaled to ``face_detect_width`` (its
      smallest window is 24 px; a 160x120 face is about 17 px) with
      ``face_scale_factor`` and ``face_min_neighbors``.  Measured on the synthetic
      sequences at 160x120: upscaled to 640 with 3 neighbours it finds the face in 69 %
      of the frames, upscaled to 480 with OpenCV's default of 5 in none.  Its false
      detections are dropped: a face must lie on the foreground (at least
      ``min_face_foreground`` of its skin box) and at least ``face_min_skin_fraction``
      of its skin box must pass a generic skin prior (the usual explicit HSV rule,
      Vezhnevets et al. 2003: hue in the wrap-around interval ``skin_prior_hue`` =
      330..50 degrees, saturation in ``skin_prior_saturation``, value at least
      ``skin_prior_min_value``; with 3 neighbours the cascade also fires on shirts and
      wooden furniture); 0 switches the prior off.  A face is at the top of the
      person: a detection with more than ``face_max_fill_above`` of the band two box
      heights above it on the foreground is inside the body (a bare arm, the chest) and
      dropped; 1 switches the check off.  Chosen on the development set's validation
      clips: the accepted detections on the head had at most 0.21 of that band on the
      foreground, those off it 0.77 (on test: up to 0.66 on the head; 0.62-1.0 for three
      clips' first detections, which were off the head, two of them their start).
      After ``silhouette_face_after`` frames searched without a detection (1 s at 25 fps), the skin at the top of the
      silhouette is taken for the face where the cascade finds none (the cascade
      missed the avatar's face in the first 75 frames of 16 of the development set's 36
      clips: a face turned a little away, dark skin, a small face).

      The skin sample is the foreground pixels of the central ``skin_box`` fraction
      (width, height) of the face box; the clothes sample the foreground pixels of
      ``clothes_box`` = (dx, dy, w, h) in face-box units from the face box's
      bottom-centre (w, h the total size).  One Gaussian over (H, S) of HSV each
      (OpenCV units: H 0..180, circular, centred on the sample's circular mean;
      S 0..255), fitted with ``colour_trim_iterations`` rounds of dropping sample
      pixels beyond 3 sigma, standard deviations floored at ``min_hue_std`` /
      ``min_saturation_std``.  A pixel is skin / clothes where its Gaussian (scaled to 1
      at the mean) exceeds ``skin_threshold`` / ``clothes_threshold``; ``unmatched``
      decides the others.

      Head = skin inside the ellipse of inertia of the face box's skin pixels
      (semi-axes 2 sqrt(eigenvalues) of their covariance, the exact axes for a filled
      ellipse) times ``head_ellipse_scale``; arms = other skin.  The Haar box frames the
      inner face (brows to mouth), so its skin's ellipse is smaller than the head: 1.5
      makes it cover the head (on the synthetic 'joy' sequence scales 1.0 / 1.2 / 1.4 /
      1.6 gave a head IoU of 0.53 / 0.66 / 0.75 / 0.78 against the true head class).
      With ``track_head`` the ellipse follows the head: each frame its centre moves to
      the centroid of the skin inside the ellipse enlarged by ``head_search_scale`` (one
      mean-shift step; axes fixed).  ``class_open_px`` / ``class_close_px``: the
      opening then closing of each class.

    Edges (3.5.1)
      Canny non-maximum suppression and hysteresis on the Deriche gradient with
      ``edge_low`` / ``edge_high`` (grey levels / px), kept inside the silhouette, plus
      the silhouette's boundary.

    Checks of the background frames
      With ``check_background`` learning fails with :class:`BackgroundNotEmptyError`
      when more than ``motion_fraction`` of the pixels have a temporal grey standard
      deviation above ``motion_std`` (someone moving), when a skin-coloured face (by
      the learned skin model: skin in the face's box and less than half as much around
      it, so that a wall or wood of skin-like colour, on which the cascade also fires,
      is no face) is detected in the middle background frame, or when less
      than ``min_face_foreground`` of the face's skin box differs from the background
      (someone standing still in the background frames).
    """

    background_method: BackgroundMethod = BackgroundMethod.GRADIENT_CHROMA
    deriche_alpha: float = 1.0
    deriche_tol: float = 1e-4
    min_gradient: float = 1.0
    min_orientation_std_rad: float = 0.15
    max_orientation_std_rad: float = 0.5
    min_chroma_std: float = 4.0
    background_threshold: float = 0.01
    luminance_threshold: float = 0.2
    luminance_gain_sigma_px: float = 20.0
    new_edge_gradient: float = 3.0
    rgb_threshold: float = 30.0
    mog2_history: int = 500
    mog2_var_threshold: float = 16.0
    mog2_detect_shadows: bool = True
    mog2_learning_rate: float = 0.001
    open_px: int = 3
    close_px: int = 5

    face_detect_width: int = 640
    face_scale_factor: float = 1.1
    face_min_neighbors: int = 3
    face_min_skin_fraction: float = 0.3
    face_max_fill_above: float = 0.5
    silhouette_face_after: int = 25
    skin_prior_hue: tuple[int, int] = (165, 25)
    skin_prior_saturation: tuple[int, int] = (25, 230)
    skin_prior_min_value: int = 40
    skin_box: tuple[float, float] = (0.6, 0.7)
    clothes_box: tuple[float, float, float, float] = (0.0, 0.9, 1.4, 1.0)
    min_hue_std: float = 2.0
    min_saturation_std: float = 6.0
    colour_trim_iterations: int = 2
    skin_threshold: float = 0.01
    clothes_threshold: float = 0.01
    unmatched: Unmatched = Unmatched.NEAREST
    head_ellipse_scale: float = 1.5
    track_head: bool = True
    head_search_scale: float = 1.3
    class_open_px: int = 3
    class_close_px: int = 3

    edge_low: float = 2.0
    edge_high: float = 5.0

    check_background: bool = True
    motion_std: float = 12.0
    motion_fraction: float = 0.01
    min_face_foreground: float = 0.4

    def __post_init__(self):
        if not isinstance(self.background_method, BackgroundMethod):
            raise TypeError(f"background_method must be a BackgroundMethod, got {self.background_method!r}")
        if not isinstance(self.unmatched, Unmatched):
            raise TypeError(f"unmatched must be an Unmatched, got {self.unmatched!r}")
        if not (self.luminance_threshold >= 0 and math.isfinite(self.luminance_threshold)):
            raise ValueError(f"FrontendConfig.luminance_threshold must be >= 0 (0: off), got {self.luminance_threshold}")
        for name in ("deriche_alpha", "deriche_tol", "min_orientation_std_rad", "max_orientation_std_rad", "min_chroma_std", "rgb_threshold",
                     "mog2_var_threshold", "face_scale_factor", "min_hue_std", "min_saturation_std",
                     "head_ellipse_scale", "head_search_scale", "edge_high", "luminance_gain_sigma_px"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"FrontendConfig.{name} must be positive, got {v}")
        if not (self.new_edge_gradient == 0 or self.new_edge_gradient >= self.min_gradient):
            raise ValueError(f"new_edge_gradient must be 0 (off) or at least min_gradient ({self.min_gradient}), got "
                             f"{self.new_edge_gradient!r}")
        if int(self.silhouette_face_after) != self.silhouette_face_after or self.silhouette_face_after < 0:
            raise ValueError(f"silhouette_face_after must be a whole number of frames >= 0, got "
                             f"{self.silhouette_face_after!r}")
        if not 0 <= self.face_min_skin_fraction <= 1 or not 0 <= self.min_face_foreground <= 1:
            raise ValueError("face_min_skin_fraction and min_face_foreground are fractions in [0, 1]")
        if not 0 <= self.face_max_fill_above <= 1:
            raise ValueError(f"face_max_fill_above is a fraction in [0, 1] (1: no check), got {self.face_max_fill_above!r}")
        for name in ("background_threshold", "skin_threshold", "clothes_threshold"):
            v = getattr(self, name)
            if not 0 < v < 1:
                raise ValueError(f"FrontendConfig.{name} is a probability in (0, 1), got {v}")
        if not 0 <= self.edge_low <= self.edge_high:
            raise ValueError(f"need 0 <= edge_low <= edge_high, got {self.edge_low}, {self.edge_high}")
        if self.face_scale_factor <= 1:
            raise ValueError(f"face_scale_factor must be > 1, got {self.face_scale_factor}")
        for name in ("open_px", "close_px", "class_open_px", "class_close_px"):
            if getattr(self, name) < 0:
                raise ValueError(f"FrontendConfig.{name} must be >= 0, got {getattr(self, name)}")

    def scaled_px(self, px_at_160: int, width: int) -> int:
        """A kernel size given at 160 px width, for a frame ``width`` px wide (odd, or 0)."""
        if px_at_160 <= 0:
            return 0
        n = max(1, int(round(px_at_160 * width / 160.0)))
        return n if n % 2 == 1 else n + 1

    @staticmethod
    def mahalanobis_sq(threshold: float) -> float:
        """The squared Mahalanobis distance at which ``exp(-m^2/2)`` equals ``threshold``."""
        return -2.0 * math.log(threshold)
