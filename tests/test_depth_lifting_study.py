"""experiments/depth_lifting.py on a synthetic clip and a track made from its truth: every
setting of the grid is scored, weight 0 scores as the track itself, the tables are
written, and --true-2d lifts the truth."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

import jaxmocap as jm
from jaxmocap import armnet

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

import depth_lifting  # noqa: E402


@pytest.fixture(scope="module")
def tracks(tmp_path_factory):
    from jaxmocap.synth import make_sequence

    root = tmp_path_factory.mktemp("study")
    seq = make_sequence("asking", seed=3, first_frames=5)
    (root / "devset" / "clips").mkdir(parents=True)
    jm.save_sequence(root / "devset" / "clips" / "clip_a.npz", seq)
    (root / "tracks").mkdir()
    shape = np.ones((8, 3))
    joints = np.stack([np.asarray(jm.joints_cam_mm(a.astype(np.float32), t.astype(np.float32), shape.astype(np.float32)))
                       for a, t in zip(seq.angles, seq.translation)])
    np.savez(root / "tracks" / "clip_a.npz", angles=seq.angles, translation=seq.translation, joints=joints,
             joint_names=np.array(jm.JOINT_NAMES), shape=shape, frame_index=np.arange(len(seq.angles)))
    return root


def test_the_grid_is_scored_and_weight_0_is_the_track(tracks):
    out = tracks / "out"
    assert depth_lifting.main(["--tracks", str(tracks / "tracks"), "--devset", str(tracks / "devset"),
                               "--weights", "0,1", "--neighbours", "5,170", "--out", str(out)]) == 0
    d = json.loads((out / "depth_lifting.json").read_text())
    row = d["clips"]["clip_a"]
    assert set(row) == {"tracker", "0/5", "0/170", "1/5", "1/170"} and d["best"] in row
    for k in ("0/5", "0/170"):
        assert row[k]["root_relative_mm"] == pytest.approx(row["tracker"]["root_relative_mm"], abs=0.5)
    assert all(np.isfinite(v["root_relative_mm"]) for v in row.values())
    assert "| 1/170 |" in (out / "depth_lifting.md").read_text()


def test_the_networks_depths_are_scored_beside_the_lifting(tracks):
    """--net: the shipped arm keypoint network's depths at weight 0 score as the track
    (and as the lifting alone after it), at weight 1 the network's depths alone."""
    out = tracks / "out_net"
    assert depth_lifting.main(["--tracks", str(tracks / "tracks"), "--devset", str(tracks / "devset"),
                               "--weights", "1", "--neighbours", "170", "--net", str(armnet.DEFAULT_FILE),
                               "--network-weights", "0,1", "--out", str(out)]) == 0
    row = json.loads((out / "depth_lifting.json").read_text())["clips"]["clip_a"]
    assert {"net/0", "net/1", "1/170+net/0", "1/170+net/1", "fused/1/170", "net-ema0.5/1"} <= set(row)
    rr = {k: v["root_relative_mm"] for k, v in row.items()}
    assert rr["net/0"] == pytest.approx(rr["tracker"], abs=0.5)
    assert rr["1/170+net/0"] == pytest.approx(rr["1/170"], abs=0.5)
    assert rr["1/170+net/1"] == pytest.approx(rr["net/1"], abs=0.5)  # the lifting is replaced
    assert rr["net/1"] != pytest.approx(rr["tracker"], abs=0.5)
    assert 0 < row["net/truth-depth-error"]["depth_mm"] < 1  # arm lengths


def test_true_2d_lifts_the_truth(tracks):
    out = tracks / "out_true"
    assert depth_lifting.main(["--tracks", str(tracks / "tracks"), "--devset", str(tracks / "devset"),
                               "--neighbours", "170", "--true-2d", "--out", str(out)]) == 0
    row = json.loads((out / "depth_lifting.json").read_text())["clips"]["clip_a"]
    assert set(row) == {"tracker", "truth/170"}
    # the truth's image kept: only depth moves, so the 2-D error stays nil
    assert row["truth/170"]["image_px"] < 0.01 and row["truth/170"]["root_relative_mm"] > 0


def test_bad_lists_are_refused(tracks):
    with pytest.raises(SystemExit, match="--weights"):
        depth_lifting.main(["--tracks", str(tracks / "tracks"), "--weights", "a,b"])
    with pytest.raises(SystemExit, match="no saved tracks"):
        depth_lifting.main(["--tracks", str(tracks / "nothing")])
