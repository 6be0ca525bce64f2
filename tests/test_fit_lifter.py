"""experiments/fit_lifter.py on the committed excerpt of an allowed content: the file it
writes loads, holds every frame of the takes read, and says how it was made; the
development set's takes are left out; a mirror of too few takes is refused."""

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

import fit_lifter  # noqa: E402

EXCERPT = Path(__file__).parent / "data" / "bandai_punch_excerpt.bvh"
DATA = "dataset/Bandai-Namco-Research-Motiondataset-1/data"


def _mirror(root: Path, names) -> Path:
    d = root / DATA
    d.mkdir(parents=True)
    for name in names:
        shutil.copy(EXCERPT, d / name)
    (d / "dataset-1_bye_normal_001.bvh").write_text("reserved: never read")
    (root / "dataset" / "Bandai-Namco-Research-Motiondataset-2" / "data").mkdir(parents=True)
    return root


def _devset(root: Path, sources) -> Path:
    root.mkdir()
    (root / "manifest.json").write_text(json.dumps({"clips": [{"source": s} for s in sources]}))
    return root


def test_the_lifter_is_made_from_the_allowed_takes_less_the_devsets(tmp_path):
    from jaxmocap.lifting import load, load_info

    names = [f"dataset-1_{c}_normal_001.bvh" for c in ("punch", "slash", "kick", "bow", "run", "walk")]
    mirror = _mirror(tmp_path / "mirror", names)
    devset = _devset(tmp_path / "devset", [f"{DATA}/{names[0]}"])
    out = tmp_path / "lifter.npz"
    assert fit_lifter.main(["--mirror", str(mirror), "--devset", str(devset), "--out", str(out)]) == 0
    info = load_info(out)
    lifter = load(out)
    assert info["takes"] == 5 and info["takes_excluded_devset"] == 1  # the punch take left out
    assert lifter.n_frames == info["frames"] and info["frames"] % 5 == 0 and info["frames"] >= 5 * 8
    assert info["credit"] and info["script"] == "experiments/fit_lifter.py"
    # the held-out take is the same motion seen from another side on another body: its
    # depths are lifted nearer than either baseline
    check = info["held_out_check"]
    assert check["takes"] >= 1 and check["lifted_mm"] < min(check["shoulder_plane_mm"], check["training_mean_mm"])
    assert np.isfinite(np.asarray(lifter.features)).all()


def test_too_few_takes_are_refused(tmp_path):
    mirror = _mirror(tmp_path / "mirror", ["dataset-1_punch_normal_001.bvh"])
    devset = _devset(tmp_path / "devset", [])
    with pytest.raises(SystemExit, match="too few"):
        fit_lifter.main(["--mirror", str(mirror), "--devset", str(devset), "--out", str(tmp_path / "x.npz")])
