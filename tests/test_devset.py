"""The development set's builder (experiments/make_devset.py, experiments/motion_data.py)
on a committed excerpt of an allowed content, and the start on its clips: every clip
starts (the face found at the frames' own size, the first frame calibrated)."""

import dataclasses
import json
import shutil
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import jaxmocap as jm

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

import make_devset  # noqa: E402
import motion_data  # noqa: E402

EXCERPT = Path(__file__).parent / "data" / "bandai_punch_excerpt.bvh"
FAST = jm.TrackerConfig(registration=jm.RegistrationConfig(region_iters=40, edge_iters=20), progress=False)
#: the short clips here: the face detector alone for 3 frames (25 in the default), then the
#: skin at the top of the silhouette too
START = dataclasses.replace(FAST, frontend=jm.FrontendConfig(silhouette_face_after=3))


@pytest.fixture(scope="module")
def mirror(tmp_path_factory):
    """A checkout-like mirror holding the excerpt under two allowed names and a file of a
    reserved content (which nothing may open)."""
    root = tmp_path_factory.mktemp("mirror")
    d = root / "dataset" / "Bandai-Namco-Research-Motiondataset-1" / "data"
    d.mkdir(parents=True)
    for name in ("dataset-1_punch_normal_001.bvh", "dataset-1_slash_normal_001.bvh"):
        shutil.copy(EXCERPT, d / name)
    (d / "dataset-1_bye_normal_001.bvh").write_text("reserved: never read")
    (d / "dataset-1_unknown_normal_001.bvh").write_text("not an allowed content")
    (root / "dataset" / "Bandai-Namco-Research-Motiondataset-2" / "data").mkdir(parents=True)
    return root


def test_reserved_contents_are_never_listed_nor_read(mirror):
    m = motion_data.Mirror(mirror)
    names = [Path(n).name for n in m.allowed_files()]
    assert names == ["dataset-1_punch_normal_001.bvh", "dataset-1_slash_normal_001.bvh"]
    for reserved in ("dataset-1_bye_normal_001.bvh", "dataset-2_raise-up-both-hands_active_001.bvh",
                     "dataset-2_wave-left-hand_happy_003.bvh", "dataset-1_call_normal_002.bvh"):
        with pytest.raises(motion_data.ReservedContentError, match="reserved"):
            m.read_text(f"dataset/Bandai-Namco-Research-Motiondataset-1/data/{reserved}")
    with pytest.raises(ValueError, match="not among the allowed"):
        motion_data.check_allowed("dataset-1_unknown_normal_001.bvh")
    assert motion_data.parse_name("x/dataset-1_walk-back_not-confident_001.bvh") == dict(
        dataset=1, content="walk-back", style="not-confident", take=1)


@pytest.fixture(scope="module")
def built(mirror, tmp_path_factory):
    """Three short clips of the excerpt, one per background style (the builder's clip
    function with fewer frames than the real set's 100 to keep the test short)."""
    out = tmp_path_factory.mktemp("devset")
    entries = []
    for index in range(3):
        c = dict(file="dataset/Bandai-Namco-Research-Motiondataset-1/data/dataset-1_punch_normal_001.bvh", dataset=1,
                 content="punch", style="normal", start_frame_25fps=0, frames=14)
        entries.append(make_devset.build_clip(str(mirror), c, index, 0, str(out)))
    return out, entries


def test_built_clips_hold_their_settings_and_ground_truth(built):
    out, entries = built
    assert sorted(e["background"] for e in entries) == sorted(make_devset.STYLES)
    for e in entries:
        seq = jm.load_sequence(out / "clips" / f"{e['name']}.npz")
        assert seq.camera.size == make_devset.SIZE and seq.fps == make_devset.FPS
        assert seq.n_frames == e["frames"] == 14 and len(seq.background) == 25
        assert make_devset.DISTANCE_MM[0] <= e["distance_mm"] <= make_devset.DISTANCE_MM[1]
        assert all(abs(v - 1) <= make_devset.MAX_DEVIATION + 1e-9 for v in e["subject"]["scales"].values())
        assert e["retarget"]["mean_error_mm"] < 25 and e["source"].endswith("punch_normal_001.bvh")
        # framed like a webcam: the head and the trunk in view in every frame
        assert (seq.class_maps == jm.HEAD).any(axis=(1, 2)).all() and (seq.class_maps == jm.CLOTHES).any(axis=(1, 2)).all()
        assert json.loads(json.dumps(e)) == e
    assert [e["split"] for e in entries] == ["test", "validation", "test"]


@pytest.mark.slow
def test_every_clip_starts(built):
    """The default start on each clip (every background style, the skin-coloured room
    included): the face is found at the frames' own size and the first frame with it is
    calibrated; no start failure."""
    out, entries = built
    for e in entries:
        seq = jm.load_sequence(out / "clips" / f"{e['name']}.npz")
        session = jm.Session(camera=seq.camera, background=seq.background, config=START)
        est = None
        for k, frame in enumerate(seq.frames):
            with warnings.catch_warnings():  # the calibration's warnings (a high F: the avatar is not the model)
                warnings.simplefilter("ignore", RuntimeWarning)
                est = session.push(frame)
            if est is not None:
                break
        assert est is not None, f"{e['name']}: no start in its {seq.n_frames} frames"
        assert session.calibration is not None and np.isfinite(est.joints_cam_mm).all()
        # (the calibration's accuracy on real motion is measured by experiments/accuracy.py:
        # these first poses, a boxer's guard, are far from its start pose)
        assert 0 < session.calibration["depth_mm"] < 4000 and session.frontend.face_source in ("detector", "silhouette")


def test_the_start_waits_for_a_face_and_says_when_none_comes(built):
    out, entries = built
    seq = jm.load_sequence(out / "clips" / f"{entries[0]['name']}.npz")
    cfg = dataclasses.replace(FAST, start_search_frames=3)
    session = jm.Session(camera=seq.camera, background=seq.background, config=cfg)
    empty = seq.background[0]
    assert session.push(empty) is None and session.push(empty) is None
    from jaxmocap.frontend import NoFaceFoundError

    with pytest.raises(NoFaceFoundError, match="the first 3 frames"):
        session.push(empty)
