"""jaxmocap: monocular 3D upper-body motion capture in JAX."""

from .body import (
    ANGLE_MAX_RAD,
    ANGLE_MIN_RAD,
    ANGLE_NAMES,
    ARMS,
    BACKGROUND,
    BAP_IDS,
    CLASS_NAMES,
    CLOTHES,
    EVAL_JOINTS,
    HEAD,
    JOINT_NAMES,
    JOINT_PARENTS,
    N_ANGLES,
    SEGMENT_NAMES,
    Body,
    Kinematics,
    Proportions,
    clip_angles,
    default_shape,
    degrees,
    forward_kinematics,
    joints_cam_mm,
    validate_angles,
    within_limits,
)
from .camera import Camera
from .mesh import BodyModel, MeshConfig, default_model
from .sequence import Sequence, load_sequence, save_sequence

__version__ = "0.1.0"
from .evaluate import Errors, MistrackCriteria, joint_errors
from .frontend import Frontend, FrontendConfig
from .observation import Observation, observation_from_class_map
from .register import GradientConfig, RegistrationConfig
from .track import Session, Track, TrackerConfig, TrackingError, track
from .costs import evaluate_poses
from .calibrate import CalibrationConfig, calibrate
from .filter import ParticleFilterConfig
from .lifting import DepthLiftingConfig
from .render import RenderConfig
from . import keypoints
from . import render
from . import sharding
