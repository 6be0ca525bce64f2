"""Record the golden calibration that ``tests/test_calibrate.py`` compares with.

First recorded with the single-module calibration of commit 34e6c39 (its flat
``CalibrationConfig(depth_steps=23, pose_iters=40, shape_iters=40,
restart_factors=(1.0,))``); recorded again with this script when the renderer's
structure changed (each upper arm split by the sleeve border's plane instead of the
border's faces as pieces of their own, 2026-12-24) and when the default mesh's row spans
became half-planes (a pixel off OpenCV's rule on about 1% of the rows, the same day), on
the same frame and settings: the
``quick`` fixture's (the ``raising_arms`` gesture, seed 5, one 80x60 frame at 1,700 mm).
Rerun only when a change of the calibration's results is intended, and say so in the
commit.

    python tests/data/record_golden_calibration.py
"""

import sys
import warnings
from pathlib import Path

import numpy as np

import jaxmocap as jm
from jaxmocap.calibrate import calibrate
from jaxmocap.synth import make_sequence

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from test_calibrate import QUICK  # noqa: E402  (the settings the test compares with)


def main():
    seq = make_sequence("raising_arms", seed=5, n_frames=1, width=80, height=60, distance_mm=1700.0)
    obs = jm.observation_from_class_map(seq.class_maps[0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # few iterations: a high residual
        shape, (angles, translation), report = calibrate(obs, camera=seq.camera, model=jm.default_model(), config=QUICK)
    path = Path(__file__).with_name("golden_calibration.npz")
    np.savez_compressed(path, shape=np.asarray(shape), angles=np.asarray(angles), translation=np.asarray(translation),
                        residual_final=np.float64(report["residual_final"]), depth_mm=np.float64(report["depth_mm"]))
    print("wrote", path, "depth", report["depth_mm"], "F", report["residual_final"])


if __name__ == "__main__":
    main()
