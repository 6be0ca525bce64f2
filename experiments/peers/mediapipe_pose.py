"""MediaPipe Pose on sequence files: the peer the accuracy benchmark measures beside the
tracker.  Runs in a virtual environment of its own with ``mediapipe==0.10.21`` (never a
dependency of jaxmocap: ``experiments/accuracy.py --peer mediapipe`` makes it):

    VENV/bin/python experiments/peers/mediapipe_pose.py OUT.npz SEQ.npz [SEQ.npz ...]

For each sequence it runs ``mediapipe.solutions.pose.Pose`` (video mode, model
complexity 1, the full landmark model bundled in the wheel) over the frames and writes
``OUT.npz`` with, per sequence (key prefix = the sequence's index), ``world`` (T, 33, 3)
metres (MediaPipe's world landmarks: origin between the hips, axes as the image's: x
right, y down, z away from the camera), ``image`` (T, 33, 2) pixels, ``visibility`` (T,
33), ``detected`` (T,) and ``seconds`` (T,) per frame.
"""

import sys
import time

import numpy as np


def run(path):
    import mediapipe as mp

    frames = np.load(path)["frames"]
    T, H, W = frames.shape[:3]
    world = np.zeros((T, 33, 3))
    image = np.zeros((T, 33, 2))
    vis = np.zeros((T, 33))
    detected = np.zeros(T, bool)
    seconds = np.zeros(T)
    with mp.solutions.pose.Pose(static_image_mode=False, model_complexity=1, smooth_landmarks=True,
                                enable_segmentation=False) as pose:
        for t in range(T):
            t0 = time.perf_counter()
            rgb = np.ascontiguousarray(frames[t][..., ::-1])
            res = pose.process(rgb)
            seconds[t] = time.perf_counter() - t0
            if res.pose_world_landmarks is None or res.pose_landmarks is None:
                continue
            detected[t] = True
            world[t] = [(p.x, p.y, p.z) for p in res.pose_world_landmarks.landmark]
            image[t] = [(p.x * W, p.y * H) for p in res.pose_landmarks.landmark]
            vis[t] = [p.visibility for p in res.pose_landmarks.landmark]
    return dict(world=world, image=image, visibility=vis, detected=detected, seconds=seconds)


def main(argv):
    out, paths = argv[0], argv[1:]
    data = {}
    for i, p in enumerate(paths):
        for k, v in run(p).items():
            data[f"{i}_{k}"] = v
    np.savez_compressed(out, **data)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
