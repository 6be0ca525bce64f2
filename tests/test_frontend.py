"""The front end end-to-end on drawn scenes with known class maps, and its bad input."""

import dataclasses

import numpy as np
import pytest

import jaxmocap.frontend.frontend as fe_module
from jaxmocap.body import ARMS, CLOTHES, HEAD
from jaxmocap.frontend import (
    BackgroundMethod,
    BackgroundNotEmptyError,
    Frontend,
    FrontendConfig,
    FrontendError,
    NoFaceFoundError,
)
from jaxmocap.frontend.background import frame_features
from jaxmocap.frontend.edges import silhouette_boundary, silhouette_edges
from jaxmocap.frontend.toyscene import toy_face_box, toy_frames
from jaxmocap.observation import Observation, edge_distance_map


@pytest.fixture(scope="module")
def scene():
    bg, _ = toy_frames(12, person=False, seed=1)
    frames, maps = toy_frames(2, seed=2)
    return bg, frames, maps


@pytest.fixture(scope="module")
def learned(scene):
    bg, frames, _ = scene
    return Frontend().learn(bg, frames[0], face_box=toy_face_box())


def _iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


def test_observation_types(learned, scene):
    _, frames, _ = scene
    obs = learned.observe(frames[1])
    assert isinstance(obs, Observation)
    assert obs.labels.shape == (120, 160) and obs.labels.dtype == np.int32
    assert obs.edge_distance_px.dtype == np.float32 and obs.foreground.dtype == bool
    labels, fg = np.asarray(obs.labels), np.asarray(obs.foreground)
    assert set(np.unique(labels)) <= {0, 1, 2, 3}
    assert not (labels > 0)[~fg].any()


def test_classes_match_the_drawn_person(learned, scene):
    _, frames, maps = scene
    r = learned.process(frames[1])
    truth = maps[1]
    assert _iou(r.foreground, truth > 0) > 0.9
    assert _iou(r.labels == CLOTHES, truth == CLOTHES) > 0.9
    assert _iou(r.labels == HEAD, truth == HEAD) > 0.7
    # the drawn neck counts as arms (skin outside the head ellipse)
    assert _iou(r.labels == ARMS, truth == ARMS) > 0.6


def test_edges_inside_silhouette_and_distance_map(learned, scene):
    _, frames, maps = scene
    r = learned.process(frames[1])
    assert not r.edges[~r.foreground].any()
    assert r.edges[silhouette_boundary(r.foreground)].all()
    np.testing.assert_array_equal(r.edge_distance_px, edge_distance_map(r.edges))
    assert (r.edge_distance_px[r.edges] == 0).all() and (r.edge_distance_px[~r.edges] >= 1).all()
    # an inner edge: the neck / shirt boundary (skin over clothes at the top of the torso)
    top = int(48)
    assert r.edges[top - 1 : top + 2, 76:84].any()


def test_inner_step_edge_is_found():
    """A two-tone foreground square: the step inside it is an edge, found within 1 px."""
    img = np.full((60, 80, 3), 60, np.uint8)
    img[:, 40:] = 160
    cfg = FrontendConfig()
    f = frame_features(img, cfg)
    fg = np.zeros((60, 80), bool)
    fg[10:50, 20:60] = True
    e = silhouette_edges(f.gx, f.gy, fg, cfg)
    inner = e[12:48, 22:58]
    cols = np.nonzero(inner.any(axis=0))[0] + 22
    assert set(cols) <= {39, 40} and inner.any(axis=0).sum() >= 1
    assert inner[:, 39 - 22 : 41 - 22].any(axis=1).all()


def test_head_ellipse_follows_the_head():
    bg, _ = toy_frames(12, person=False, seed=1)
    frames, _ = toy_frames(1, seed=2)
    fe = Frontend().learn(bg, frames[0], face_box=toy_face_box())
    x0 = fe.head_ellipse.centre[0]
    for dx in (2, 4, 6, 8):
        moved, maps = toy_frames(1, seed=3 + dx, dx=dx)
        r = fe.process(moved[0])
    assert abs(fe.head_ellipse.centre[0] - (x0 + 8)) < 1.5
    assert _iou(r.labels == HEAD, maps[0] == HEAD) > 0.7
    fixed = Frontend(FrontendConfig(track_head=False)).learn(bg, frames[0], face_box=toy_face_box())
    fixed.process(moved[0])
    assert fixed.head_ellipse.centre[0] == pytest.approx(x0)


@pytest.mark.parametrize("method", list(BackgroundMethod))
def test_every_background_method_runs_the_pipeline(method, scene):
    bg, frames, maps = scene
    fe = Frontend(FrontendConfig(background_method=method)).learn(bg, frames[0], face_box=toy_face_box())
    r = fe.process(frames[1])
    assert _iou(r.foreground, maps[1] > 0) > 0.85
    assert _iou(r.labels == CLOTHES, maps[1] == CLOTHES) > 0.85


def test_frame_size_scales_kernels():
    bg, _ = toy_frames(6, 320, 240, person=False, seed=1)
    frames, maps = toy_frames(2, 320, 240, seed=2)
    fe = Frontend().learn(bg, frames[0], face_box=toy_face_box(320, 240))
    r = fe.process(frames[1])
    assert _iou(r.foreground, maps[1] > 0) > 0.9
    assert _iou(r.labels == HEAD, maps[1] == HEAD) > 0.7
    assert FrontendConfig().scaled_px(3, 640) == 13 and FrontendConfig().scaled_px(3, 160) == 3


# ----------------------------------------------------------------------------- bad input


def test_config_is_validated():
    with pytest.raises(TypeError, match="BackgroundMethod"):
        FrontendConfig(background_method="mog2")
    with pytest.raises(ValueError, match="deriche_alpha"):
        FrontendConfig(deriche_alpha=0.0)
    with pytest.raises(ValueError, match="probability"):
        FrontendConfig(background_threshold=1.5)
    with pytest.raises(dataclasses.FrozenInstanceError):
        FrontendConfig().rgb_threshold = 3.0
    with pytest.raises(TypeError, match="FrontendConfig"):
        Frontend(config={"rgb_threshold": 3})


def test_grey_frames_are_refused(scene, learned):
    bg, frames, _ = scene
    grey = frames[1].mean(axis=2).astype(np.uint8)
    with pytest.raises(FrontendError, match="grey"):
        learned.observe(grey)
    with pytest.raises(FrontendError, match="grey"):
        learned.observe(grey[..., None])
    with pytest.raises(FrontendError, match="grey"):
        Frontend().learn([b.mean(axis=2).astype(np.uint8) for b in bg], frames[0])
    with pytest.raises(FrontendError, match="uint8"):
        learned.observe(frames[1].astype(np.float32))
    with pytest.raises(FrontendError, match="BGRA"):
        learned.observe(np.concatenate([frames[1], frames[1][..., :1]], axis=2))


def test_frame_size_mismatch(scene, learned):
    bg, frames, _ = scene
    with pytest.raises(FrontendError, match="160x120.*resize"):
        learned.observe(np.zeros((240, 320, 3), np.uint8))
    with pytest.raises(FrontendError, match="first_frame is 80x60"):
        Frontend().learn(bg, frames[0][:60, :80])
    mixed = list(bg[:3]) + [np.zeros((60, 80, 3), np.uint8)]
    with pytest.raises(FrontendError, match="background frame 3"):
        Frontend().learn(mixed, frames[0])


def test_empty_background_list(scene):
    _, frames, _ = scene
    with pytest.raises(FrontendError, match="empty"):
        Frontend().learn([], frames[0])
    with pytest.raises(FrontendError, match="empty"):
        Frontend().learn(np.zeros((0, 120, 160, 3), np.uint8), frames[0])
    with pytest.raises(FrontendError, match=r"\[frame\]"):
        Frontend().learn(frames[0], frames[0])


def test_observe_before_learn(scene):
    with pytest.raises(FrontendError, match="learn"):
        Frontend().observe(scene[1][0])


def test_no_face_found(scene, monkeypatch):
    bg, frames, _ = scene
    monkeypatch.setattr(fe_module, "detect_faces", lambda frame, cfg: [])
    with pytest.raises(NoFaceFoundError, match=r"face_box=\(x, y, w, h\)") as e:
        Frontend().learn(bg, frames[0], next_frames=[frames[1]])
    assert "2 frame(s)" in str(e.value)
    with pytest.raises(FrontendError, match="outside"):
        Frontend().learn(bg, frames[0], face_box=(500, 500, 10, 10))
    with pytest.raises(FrontendError, match=r"\(x, y, w, h\)"):
        Frontend().learn(bg, frames[0], face_box=(1, 2))


def test_face_found_in_a_later_frame(scene, monkeypatch):
    bg, frames, _ = scene
    calls = []

    def fake(frame, cfg):
        calls.append(frame)
        return [toy_face_box()] if len(calls) == 4 else []  # 1: background check, 2..: frames

    monkeypatch.setattr(fe_module, "detect_faces", fake)
    fe = Frontend().learn(bg, frames[0], next_frames=[frames[0], frames[1], frames[1]])
    assert fe.learned.face_frame_index == 2 and fe.learned.face_box == toy_face_box()
    assert len(calls) == 4  # stopped at the first frame with a face


def test_false_detection_on_the_background_is_skipped(scene, monkeypatch):
    bg, frames, _ = scene
    monkeypatch.setattr(fe_module, "detect_faces", lambda frame, cfg: [(5, 80, 20, 20), toy_face_box()])
    fe = Frontend().learn(bg, frames[0])
    assert fe.learned.face_box == toy_face_box()
    monkeypatch.setattr(fe_module, "detect_faces", lambda frame, cfg: [(5, 80, 20, 20)] if not np.array_equal(frame, bg[6]) else [])
    with pytest.raises(NoFaceFoundError, match="lay on the background"):
        Frontend().learn(bg, frames[0])


def test_person_moving_in_the_background_frames(scene):
    _, frames, _ = scene
    bad = np.concatenate([toy_frames(6, person=False, seed=1)[0], toy_frames(6, seed=9, dx=-30)[0]])
    with pytest.raises(BackgroundNotEmptyError, match="change over time"):
        Frontend().learn(bad, frames[0], face_box=toy_face_box())


def test_person_standing_still_in_the_background_frames(scene, monkeypatch):
    _, frames, _ = scene
    bad, _ = toy_frames(8, seed=11)  # the person is there all along
    with pytest.raises(BackgroundNotEmptyError, match="already in the 'empty'"):
        Frontend().learn(bad, frames[0], face_box=toy_face_box())
    monkeypatch.setattr(fe_module, "detect_faces", lambda frame, cfg: [toy_face_box()])
    with pytest.raises(BackgroundNotEmptyError, match="also in the 'empty' background"):
        Frontend().learn(bad, frames[0])
    # switched off: it learns (and the silhouette is then nearly empty)
    fe = Frontend(FrontendConfig(check_background=False, min_face_foreground=0.0))
    monkeypatch.setattr(fe_module, "detect_faces", lambda frame, cfg: [])
    with pytest.raises(FrontendError):  # no foreground under the face: no skin sample
        fe.learn(bad, frames[0], face_box=toy_face_box())


def test_skin_coloured_face_in_the_background_frames(scene, monkeypatch):
    bg, frames, _ = scene
    bad = bg.copy()
    x, y, w, h = 120, 10, 20, 24
    bad[:, y : y + h, x : x + w] = frames[0][20, 80]  # a skin-coloured patch
    monkeypatch.setattr(fe_module, "detect_faces", lambda frame, cfg: [(x, y, w, h)] if np.array_equal(frame, bad[len(bad) // 2]) else [])
    with pytest.raises(BackgroundNotEmptyError, match="skin-coloured face"):
        Frontend().learn(bad, frames[0], face_box=toy_face_box())
    # a detection on the textured background that is not skin-coloured is ignored
    monkeypatch.setattr(fe_module, "detect_faces", lambda frame, cfg: [(5, 80, 20, 20)] if np.array_equal(frame, bg[len(bg) // 2]) else [])
    Frontend().learn(bg, frames[0], face_box=toy_face_box())


def test_a_wall_of_skin_like_colour_is_no_face_in_the_background(scene, monkeypatch):
    """On a scene whose wall has the skin's colour, the cascade's detection there is a
    skin-coloured box with as much skin around it: no person, no error (a skin-coloured
    blob with little skin around it, as above, still is one)."""
    bg, frames, _ = scene
    skin = frames[0][20, 80]
    warm = bg.copy()
    warm[:, :40, 100:] = skin  # a wide skin-coloured wall in the top right
    x, y, w, h = 120, 10, 16, 16
    f0 = frames[0].copy()
    f0[:40, 100:] = skin  # the same wall behind the subject
    monkeypatch.setattr(fe_module, "detect_faces", lambda frame, cfg: [(x, y, w, h)] if np.array_equal(frame, warm[len(warm) // 2]) else [])
    fe = Frontend().learn(warm, f0, face_box=toy_face_box())
    assert fe.ready


def test_detection_that_is_not_skin_coloured_is_skipped(scene, monkeypatch):
    bg, frames, _ = scene
    shirt = (64, 52, 24, 24)  # on the foreground (the clothes), larger than the face
    monkeypatch.setattr(fe_module, "detect_faces", lambda frame, cfg: [shirt, toy_face_box()])
    assert Frontend().learn(bg, frames[0]).learned.face_box == toy_face_box()
    monkeypatch.setattr(fe_module, "detect_faces", lambda frame, cfg: [shirt])
    with pytest.raises(NoFaceFoundError, match="not skin-coloured"):
        Frontend().learn(bg, frames[0])
    # with the prior (and the check that a face is at the body's top) switched off the
    # shirt is taken for a face (and the model is wrong)
    fe = Frontend(FrontendConfig(face_min_skin_fraction=0.0, face_max_fill_above=1.0, check_background=False))
    assert fe.learn(bg, frames[0]).learned.face_box == shirt


def test_a_skin_coloured_detection_inside_the_body_is_skipped(scene, monkeypatch):
    # a box on the toy person's hanging arm (bare skin, on the foreground, the arm going
    # on above it) is no face: a face is at the top of the person
    from jaxmocap.frontend.frontend import fill_above

    bg, frames, maps = scene
    arm = (42, 78, 10, 10)
    assert (maps[0][arm[1]:arm[1] + arm[3], arm[0]:arm[0] + arm[2]] == ARMS).mean() > 0.3
    fg = maps[0] != 0
    assert fill_above(arm, fg) > 0.5 >= fill_above(toy_face_box(), fg)
    assert fill_above((10, 0, 5, 5), fg) == 0.0  # at the frame's top: nothing above
    monkeypatch.setattr(fe_module, "detect_faces", lambda frame, cfg: [arm, toy_face_box()])
    assert Frontend().learn(bg, frames[0]).learned.face_box == toy_face_box()
    monkeypatch.setattr(fe_module, "detect_faces", lambda frame, cfg: [arm] if not np.array_equal(frame, bg[6]) else [])
    with pytest.raises(NoFaceFoundError, match="inside the body"):
        Frontend().learn(bg, frames[0])
    # with the check switched off the arm is taken for a face
    fe = Frontend(FrontendConfig(face_max_fill_above=1.0))
    assert fe.learn(bg, frames[0]).learned.face_box == arm
    with pytest.raises(ValueError, match="face_max_fill_above"):
        FrontendConfig(face_max_fill_above=1.5)
