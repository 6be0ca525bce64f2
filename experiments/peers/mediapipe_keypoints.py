"""MediaPipe Pose's 2-D landmarks of any input that ``jaxmocap track`` reads, written as
the keypoint file that ``jaxmocap track INPUT --keypoints OUT.npz`` takes:

    python experiments/peers/mediapipe_keypoints.py INPUT OUT.npz [--venv DIR]

INPUT is a sequence file (``.npz``), a video file or a folder of PNG/JPEG images, read
frame by frame as ``jaxmocap track`` reads it (:func:`jaxmocap.io.sources.read_frames`:
every frame of the input, a video's empty-scene frames included, so that the rows line
up with the frames ``--keypoints`` is given with; a sequence file's own background frames
are not part of its input). MediaPipe runs in a virtual environment of its own
(``--venv``, default ``~/.cache/jaxmocap/mediapipe-0.10.21``, made with
``mediapipe==0.10.21`` on first use; MediaPipe is never a dependency of jaxmocap) by
``mediapipe_pose.py`` beside this file. ``OUT.npz`` holds ``keypoints`` (T, 6, 3): x px,
y px and confidence of the shoulders, elbows and wrists
(:func:`jaxmocap.keypoints.from_mediapipe`; confidence 0 where MediaPipe found no
person), and MediaPipe's own ``image``, ``visibility``, ``detected`` and ``world``.

On the development set's test clips MediaPipe's keypoints take the registration from
202.1 to 143.1 mm root-relative (README, Real human motion).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
from accuracy import mediapipe_python  # noqa: E402  (the venv made as the benchmark makes it)


def write_keypoints(out, landmarks: dict) -> np.ndarray:
    """``out``: the keypoints (T, 6, 3) of MediaPipe's landmarks (``image``, ``visibility``,
    ``detected``, ``world``) and the landmarks themselves; returns the keypoints."""
    from jaxmocap.keypoints import from_mediapipe

    kp = from_mediapipe(landmarks["image"], landmarks["visibility"], landmarks["detected"])
    np.savez_compressed(out, keypoints=kp, **{k: landmarks[k] for k in ("image", "visibility", "detected", "world")})
    return kp


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("input", help="a sequence file (.npz), a video file or a folder of PNG/JPEG images")
    ap.add_argument("out", help="the keypoint file to write (.npz)")
    ap.add_argument("--venv", default=os.path.expanduser("~/.cache/jaxmocap/mediapipe-0.10.21"),
                    help="MediaPipe's virtual environment (made on first use)")
    args = ap.parse_args(argv)
    from jaxmocap.io.sources import read_frames

    try:
        frames = read_frames(args.input)
    except (ValueError, FileNotFoundError) as e:
        raise SystemExit(f"mediapipe_keypoints: {e}") from None
    py = mediapipe_python(Path(args.venv))
    with tempfile.TemporaryDirectory() as tmp:
        seq, lm = Path(tmp) / "frames.npz", Path(tmp) / "landmarks.npz"
        np.savez(seq, frames=frames)
        subprocess.run([str(py), str(HERE / "mediapipe_pose.py"), str(lm), str(seq)], check=True)
        data = np.load(lm)
        landmarks = {k.partition("_")[2]: data[k] for k in data.files}
    kp = write_keypoints(args.out, landmarks)
    found = int(landmarks["detected"].sum())
    print(f"{args.out}: keypoints of {len(kp)} frames, a person found in {found}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
