"""experiments/depth_uncertainty.py: the coverage and the calibrating scale of reported
standard deviations, the maximum-likelihood fit of the floor and the scale, and the
script on a synthetic clip with a track whose depth errors are drawn from a known
spread."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

import jaxmocap as jm
from jaxmocap.lifting import DEPTH_JOINTS

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

import depth_uncertainty  # noqa: E402


def test_coverage_of_calibrated_and_of_too_small_sds():
    rng = np.random.default_rng(0)
    sd = rng.uniform(20.0, 200.0, 20000)
    err = rng.normal(size=sd.shape) * sd
    c = depth_uncertainty.calibration(err, sd)
    assert c["within_1sd"] == pytest.approx(0.683, abs=0.01) and c["within_2sd"] == pytest.approx(0.954, abs=0.01)
    assert c["scale"] == pytest.approx(1.0, abs=0.03) and c["spearman"] > 0.3
    # each quintile as well covered, the larger sds marking the larger errors
    q = c["by_quintile"]
    assert len(q) == 5 and all(abs(b["within_1sd"] - 0.683) < 0.03 for b in q)
    assert [b["abs_error_mm"] for b in q] == sorted(b["abs_error_mm"] for b in q)
    half = depth_uncertainty.calibration(err, sd / 2)
    assert half["scale"] == pytest.approx(2.0, abs=0.06) and half["within_1sd"] < 0.45
    with pytest.raises(ValueError, match="fewer than two"):
        depth_uncertainty.calibration([1.0, np.nan], [1.0, 1.0])


def test_the_fit_finds_the_floor_and_the_scale():
    rng = np.random.default_rng(1)
    spread = rng.uniform(10.0, 200.0, 40000)
    err = rng.normal(size=spread.shape) * np.sqrt(60.0 ** 2 + (1.5 * spread) ** 2)
    floor, scale = depth_uncertainty.fit_sd_model(err, spread)
    assert floor == pytest.approx(60.0, rel=0.06) and scale == pytest.approx(1.5, rel=0.04)


def test_the_depth_errors_are_relative_to_the_shoulders():
    names = list(jm.JOINT_NAMES)
    truth = np.zeros((2, len(names), 3))
    truth[..., 2] = 2000.0
    est = truth.copy()
    est[:, :, 2] += 100.0  # the whole body farther: no relative error
    est[1, names.index("l_wrist"), 2] += 30.0
    err = depth_uncertainty.depth_errors(est, truth, names)
    expected = np.zeros((2, 4))
    expected[1, list(DEPTH_JOINTS).index("l_wrist")] = 30.0
    np.testing.assert_allclose(err, expected, atol=1e-9)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """A synthetic clip and a track: the truth with each elbow's and wrist's depth moved
    by a Gaussian of sd sqrt(50^2 + (2 x spread)^2), ``spread`` saved as depth_sd_mm."""
    from jaxmocap.synth import make_sequence

    root = tmp_path_factory.mktemp("unc")
    seq = make_sequence("asking", seed=3, first_frames=5)
    (root / "devset" / "clips").mkdir(parents=True)
    jm.save_sequence(root / "devset" / "clips" / "clip_a.npz", seq)
    names = list(jm.JOINT_NAMES)
    idx = [names.index(j) for j in DEPTH_JOINTS]
    rng = np.random.default_rng(2)
    frames = np.tile(np.arange(len(seq.joints)), 200)  # many rows of the same few frames
    joints = np.asarray(seq.joints, np.float64)[frames]
    spread = np.full(joints.shape[:2], np.nan)
    spread[:, idx] = rng.uniform(10.0, 150.0, (len(frames), 4))
    joints[:, idx, 2] += rng.normal(size=(len(frames), 4)) * np.sqrt(50.0 ** 2 + (2.0 * spread[:, idx]) ** 2)
    (root / "tracks").mkdir()
    np.savez(root / "tracks" / "clip_a.npz", joints=joints, joint_names=np.array(names), frame_index=frames,
             depth_sd_mm=spread)
    np.savez(root / "tracks_without.npz", joints=joints, joint_names=np.array(names), frame_index=frames)
    return root


def test_the_script_reports_and_fits(study):
    out = study / "out"
    assert depth_uncertainty.main(["--tracks", str(study / "tracks"), "--devset", str(study / "devset"), "--fit",
                                   "--out", str(out)]) == 0
    d = json.loads((out / "depth_uncertainty.json").read_text())
    assert d["all"]["within_1sd"] < 0.5 and d["all"]["scale"] > 1.5  # the raw spread is too small
    assert d["fitted"]["sd_floor_mm"] == pytest.approx(50.0, rel=0.15)
    assert d["fitted"]["spread_scale"] == pytest.approx(2.0, rel=0.1)
    assert d["fitted"]["all"]["within_1sd"] == pytest.approx(0.683, abs=0.03)
    assert set(d["clips"]) == {"clip_a"} and "fitted (floor" in (out / "depth_uncertainty.md").read_text()


def test_tracks_without_the_uncertainty_are_refused(study, tmp_path):
    (tmp_path / "t").mkdir()
    (study / "tracks_without.npz").rename(tmp_path / "t" / "clip_a.npz")
    with pytest.raises(SystemExit, match="no depth_sd_mm"):
        depth_uncertainty.main(["--tracks", str(tmp_path / "t"), "--devset", str(study / "devset")])
    with pytest.raises(SystemExit, match="no saved tracks"):
        depth_uncertainty.main(["--tracks", str(tmp_path / "nothing")])
