"""Frame sources (jaxmocap.io.sources) on small made-up frames: the options' checks, the
limits, the sequence file and the image folder (the CLI tests in test_cli_track.py
cover videos, cameras and the messages of bad input)."""

from pathlib import Path

import cv2
import numpy as np
import pytest

import jaxmocap as jm
from jaxmocap.io import sources
from jaxmocap.io.sources import ImageFolderSource, Leading, SequenceSource, SourceOptions, open_source

W, H = 64, 48


def _frames(n, seed=0):
    return np.random.default_rng(seed).integers(0, 256, size=(n, H, W, 3), dtype=np.uint8)


def _folder(path: Path, frames, names=None, ext=".png"):
    path.mkdir(parents=True, exist_ok=True)
    for k, f in enumerate(frames):
        assert cv2.imwrite(str(path / (names[k] if names else f"{k:03d}{ext}")), f)
    return path


def test_leading_frames_or_seconds():
    assert Leading(frames=40).count(25.0) == 40 and str(Leading(frames=40)) == "40"
    assert Leading(seconds=0.5).count(30.0) == 15 and str(Leading(seconds=0.5)) == "0.5s"
    assert Leading(seconds=0.01).count(25.0) == 1  # at least one frame
    for bad in (dict(), dict(frames=2, seconds=1.0)):
        with pytest.raises(ValueError, match="exactly one"):
            Leading(**bad)
    with pytest.raises(ValueError, match="positive"):
        Leading(seconds=-1.0)


def test_parse_background(tmp_path):
    assert sources.parse_background("40") == Leading(frames=40)
    assert sources.parse_background("2.5 s") == Leading(seconds=2.5)
    f = tmp_path / "bg.mp4"
    f.write_text("x")
    assert sources.parse_background(str(f)) == f
    with pytest.raises(FileNotFoundError, match="neither a frame count"):
        sources.parse_background(str(tmp_path / "none.mp4"))
    with pytest.raises(ValueError, match="positive"):
        sources.parse_background("0")


@pytest.mark.parametrize("kw, message", [
    (dict(max_frames=0), "--max-frames must be at least 1"),
    (dict(seconds=float("nan")), "--seconds must be a positive number"),
    (dict(hfov_deg=180.0), "--hfov must be between 0 and 180"),
    (dict(hfov_deg=50.0, intrinsics=(1, 1, 1, 1)), "either --hfov or --intrinsics"),
    (dict(intrinsics=(0.0, 1.0, 2.0, 3.0)), "positive focal lengths"),
    (dict(fps=0.0), "--fps must be a frame rate"),
    (dict(delay_s=-1.0), "--delay must be a number of seconds >= 0"),
    (dict(background=Path("/no/such/background.mp4")), "does not exist"),
])
def test_bad_options_name_the_option(kw, message):
    with pytest.raises((ValueError, FileNotFoundError), match=message):
        SourceOptions(**kw)


def test_camera_and_limits():
    assert SourceOptions(intrinsics=(100.0, 101.0, 31.5, 23.5)).camera_for(W, H) == jm.Camera(W, H, 100.0, 101.0,
                                                                                            31.5, 23.5)
    assert SourceOptions(hfov_deg=40.0).camera_for(W, H) == jm.Camera.from_fov(W, H, 40.0)
    own = jm.Camera(W, H, 90.0, 90.0, 32.0, 24.0)
    assert SourceOptions().camera_for(W, H, default=own) is own
    assert SourceOptions().camera_for(W, H) == jm.Camera.from_fov(W, H, sources.DEFAULT_HFOV_DEG)
    assert SourceOptions().limit(25.0) is None
    assert SourceOptions(max_frames=7).limit(25.0) == 7
    assert SourceOptions(seconds=1.0).limit(10.0) == 10
    assert SourceOptions(seconds=1.0, max_frames=4).limit(10.0) == 4


def test_sequence_source_background_and_limits(tmp_path):
    frames, bg = _frames(10), _frames(3, seed=1)
    cam = jm.Camera(W, H, 80.0, 80.0, 31.5, 23.5)
    path = jm.save_sequence(tmp_path / "s.npz", jm.Sequence(frames=frames, background=bg, camera=cam, fps=20))
    with open_source(path) as src:
        assert isinstance(src, SequenceSource) and src.camera == cam and src.fps == 20
        assert np.array_equal(src.background, bg) and src.n_frames == 10
        got = list(src.frames())
    assert [f.index for f in got] == list(range(10)) and got[3].time_s == pytest.approx(3 / 20)
    assert np.array_equal(got[4].image, frames[4])
    with open_source(path, options=SourceOptions(background=Leading(frames=4), seconds=0.25)) as src:
        assert np.array_equal(src.background, frames[:4]) and src.n_frames == 5
        assert [f.index for f in src.frames()] == [4, 5, 6, 7, 8]
    with pytest.raises(ValueError, match="nothing would be left"):
        open_source(path, options=SourceOptions(background=Leading(seconds=0.5)))
    with pytest.raises(ValueError, match="--fps sets the frame rate of a folder of images"):
        open_source(path, options=SourceOptions(fps=10.0))


def test_image_folder_in_natural_order(tmp_path):
    frames = _frames(12)
    names = [f"img{k}.png" if k % 2 else f"IMG{k}.JPG" for k in range(12)]
    folder = _folder(tmp_path / "seq", frames, names)
    (folder / "notes.txt").write_text("not an image")
    (folder / "sub.png").mkdir()  # a folder is not an image
    src = open_source(folder, options=SourceOptions(background=Leading(frames=2), fps=4.0, max_frames=6))
    assert isinstance(src, ImageFolderSource) and src.name == "seq" and src.fps == 4.0
    assert [p.name for p in src.files[:3]] == ["IMG0.JPG", "img1.png", "IMG2.JPG"] and src.files[-1].name == "img11.png"
    assert src.camera == jm.Camera.from_fov(W, H, sources.DEFAULT_HFOV_DEG) and src.n_frames == 6
    got = list(src.frames())
    assert [f.index for f in got] == list(range(2, 8)) and [f.time_s for f in got] == pytest.approx(
        np.arange(2, 8) / 4)
    assert np.array_equal(got[1].image, frames[3])  # a PNG is lossless
    assert np.abs(got[0].image.astype(int) - frames[2]).mean() < 60  # a JPEG of noise is not
    assert src.background.shape == (2, H, W, 3) and not src.warnings


def test_image_folder_stops_at_an_image_it_cannot_use(tmp_path):
    frames = _frames(6)
    folder = _folder(tmp_path / "a", frames)
    (folder / "003.png").write_bytes(b"not a png")
    src = ImageFolderSource(folder, SourceOptions(background=Leading(frames=1)))
    assert [f.index for f in src.frames()] == [1, 2]
    assert "003.png cannot be read as an image; stopped reading there, after 2 frames" in src.warnings[0]
    folder = _folder(tmp_path / "b", frames)
    cv2.imwrite(str(folder / "004.png"), frames[4][:24, :32])
    src = ImageFolderSource(folder, SourceOptions(background=Leading(frames=1)))
    assert [f.index for f in src.frames()] == [1, 2, 3] and "is 32x24, not 64x48" in src.warnings[0]


def test_background_from_another_folder(tmp_path):
    bg = _folder(tmp_path / "bg", _frames(3, seed=2))
    folder = _folder(tmp_path / "in", _frames(4))
    src = ImageFolderSource(folder, SourceOptions(background=bg))
    assert src.background.shape == (3, H, W, 3) and src.n_frames == 4
    small = _folder(tmp_path / "small", _frames(2)[:, :24, :32])
    with pytest.raises(ValueError, match="same size"):
        ImageFolderSource(folder, SourceOptions(background=small))
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ValueError, match="holds no PNG or JPEG images"):
        ImageFolderSource(folder, SourceOptions(background=empty))


def test_input_checks():
    with pytest.raises(ValueError, match="not both"):
        sources.check_input("a.npz", 0)
    with pytest.raises(ValueError, match="no input"):
        sources.check_input(None, None)
    with pytest.raises(ValueError, match="camera index >= 0"):
        sources.check_input(None, -1)


def test_read_frames_gives_every_input_frame_in_the_sources_order(tmp_path):
    frames = _frames(5)
    cam = jm.Camera(W, H, 80.0, 80.0, 31.5, 23.5)
    seq = jm.save_sequence(tmp_path / "s.npz", jm.Sequence(frames=frames, background=_frames(2, 1), camera=cam, fps=20))
    assert np.array_equal(sources.read_frames(seq), frames)  # its frames, not its background
    folder = _folder(tmp_path / "f", frames, [f"x{k * 5}.png" for k in range(5)])  # x10 after x5
    with open_source(folder, options=SourceOptions(background=Leading(frames=1))) as src:
        via_source = [src.background[0]] + [f.image for f in src.frames()]
    assert np.array_equal(sources.read_frames(folder), frames) and np.array_equal(np.stack(via_source), frames)
    video = tmp_path / "v.avi"
    vw = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 25, (W, H))
    for f in frames:
        vw.write(f)
    vw.release()
    got = sources.read_frames(video)
    assert got.shape == frames.shape and np.abs(got.astype(int) - frames).mean() < 60  # MJPG of noise is lossy
    with pytest.raises(ValueError, match="holds no PNG or JPEG"):
        sources.read_frames(_folder(tmp_path / "empty", []))
    with pytest.raises(FileNotFoundError, match="does not exist"):
        sources.read_frames(tmp_path / "missing.npz")
    (tmp_path / "bad.mp4").write_bytes(b"not a video")
    with pytest.raises(ValueError, match="cannot read"):
        sources.read_frames(tmp_path / "bad.mp4")
