"""Record the golden tracks that ``tests/test_trackers.py`` compares the step loop with.

They were recorded with the per-frame loop that ``jaxmocap.track`` had before the
trackers became init/step objects (commit 34e6c39), on the first frames of the
``raising_arms`` gesture (seed 1, 160x120) through the real front end (the thesis's:
``FrontendConfig(new_edge_gradient=0, luminance_threshold=0)`` in today's terms, and no pose prior:
``RegistrationConfig(pose_prior_weight=0)``):
the single-hypothesis registration (40 region + 20 edge iterations) from the true first
pose and from a calibrated first frame, and the particle filter (48 particles) from the
true first pose.  The step loop reproduced them to the tests' tolerances; they were
recorded again with it (this script, unchanged) when the renderer's structure changed
on 2026-12-24 (each upper arm rasterized as its two sides split by the sleeve border's
plane, not with the 14 faces along each border as pieces of their own: a few pixels at
the border differ, and the simplex's path with them) and again when the default mesh's
row spans became half-planes (the same day: a pixel off OpenCV's rule on about 1% of the
rows).  Rerun only when a change of the
trackers' results is intended, and say so in the commit.

    python tests/data/record_golden_tracks.py
"""

import dataclasses
from pathlib import Path

import numpy as np

import jaxmocap as jm
from jaxmocap.filter import ParticleFilterConfig
from jaxmocap.synth import make_sequence

FAST = jm.TrackerConfig(registration=jm.RegistrationConfig(region_iters=40, edge_iters=20, pose_prior_weight=0.0),
                        progress=False, frontend=jm.FrontendConfig(new_edge_gradient=0.0, luminance_threshold=0.0),
                        output_smoothing=0.0, offline_smoothing_frames=0.0, depth_lifting=None,
                        arm_keypoints=False)
# the filter as it was then (the defaults before the ablation's: partitioned sampling, no moves, no prior)
PF = dataclasses.replace(FAST, particle_filter=ParticleFilterConfig.thesis(n_particles=48))


def main():
    seq = make_sequence("raising_arms", seed=1, first_frames=6)
    init = (seq.angles[0], seq.translation[0])
    out = {}
    for name, frames, cfg, pose in (("registration", 6, FAST, init), ("particle_filter", 4, PF, init),
                                    ("registration_calibrated", 3, FAST, None)):
        tr = jm.track(seq.frames[:frames], camera=seq.camera, background=seq.background, config=cfg,
                      initial_pose=pose)
        out[f"{name}_angles"] = tr.angles
        out[f"{name}_translation"] = tr.translation
        out[f"{name}_F"] = tr.region_residual
        out[f"{name}_D"] = tr.edge_residual
        out[f"{name}_shape"] = tr.shape
        print(name, np.round(np.degrees(tr.angles[-1, 10:14]), 2), tr.translation[-1])
    path = Path(__file__).with_name("golden_tracks.npz")
    np.savez_compressed(path, **out)
    print("wrote", path)


if __name__ == "__main__":
    main()
