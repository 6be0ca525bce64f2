"""Calibration experiment (thesis 3.3): synthetic subjects whose proportions differ from
the default by up to +-15 % per segment, at distances from 1.0 to 2.0 m; the first frame
is calibrated and compared with the truth.

Measured per subject: segment lengths (upper arms, forearms, shoulder breadth, vl5 to
skullbase) in % error, depth of the root in mm and in % of the distance, and the joint
error of the initial pose's elbows and wrists relative to the shoulders (mm).  Also
the same lengths after removing the global scale (the depth/size ambiguity: the
proportions alone).

    python experiments/calibration.py                   # 6 subjects x 5 distances, ~4 min
    python experiments/calibration.py --observations frontend
    python experiments/calibration.py --first-pose cactus             # the calibration pose, ~4 min
    python experiments/calibration.py --first-pose bent
    python experiments/calibration.py --config '{"shape": null}'      # no shape search: the default shape
    python experiments/calibration.py --observations model             # no model mismatch
    python experiments/calibration.py --prior-size      # subjects of the size prior's overall size
    python experiments/calibration.py --prior-size --first-pose cactus --trunk-below-vl5 550 --config '{"align": {"upright_trunk_deg": 10}}'
    # the population search (README, Calibration: the issue's table), ~5 minutes each
    python experiments/calibration.py --observations model --prior-size --first-pose cactus --config '{"shape": {"kind": "population", "planar_arms_weight": 1.0}}'
    python experiments/calibration.py --prior-size --first-pose cactus --trunk-below-vl5 550 --config '{"shape": {"kind": "population", "planar_arms_weight": 1.0}}'

``--config`` takes CalibrationConfig's fields as JSON, its steps' configs as objects:
``{"start_pose": ..., "depth": {DepthSearchConfig}, "align": {PoseAlignConfig}, "shape":
{"kind": "simplex", SimplexShapeSearch} | {"kind": "population", "population":
{CrossEntropyConfig}, "planar_arms_weight": ...} | null, "trunk_below_vl5_mm": ...,
"warn_residual": ...}`` (:func:`calibration_config`, through ``jaxmocap.serialize``).

``--observations model`` calibrates the model's own label maps rendered at the subject's
proportions and true pose (F is 0 there), which leaves the search and the size prior;
each row also has the depth error the size prior alone implies and the arm error with
the estimate's overall scale divided out.

``--prior-size`` scales each subject as a whole so that its overall size is the size
prior's (``size_matched``): the proportions still differ by up to +-15 % per segment, but
the depth/size ambiguity, which no single view resolves, no longer enters the absolute
lengths and the depth.

Each row also reports F at the true pose with the default shape and with the subject's
own proportions, which elbows and wrists fell outside the frame and which parts reached
its edge.  A posed first frame (``--first-pose cactus`` or ``bent``) is moved so that
the elbows are centred and the fingertips lie inside the top edge (FIRST_FRAME_MARGIN;
before 2026-12-17 the sequence's own framing cut raised fingertips off at 1 m).  The
first calibration compiles (about 100 s on 2 cores), the others take about 3 s.

Options measured here and retired from the calibration (a gradient refinement, a size
prior over the bones, head/body silhouettes in the shape step, pose and shape together
by the simplex, arm proposals, a neck, tapered limbs, paddle hands): their commands and
figures are in the README's history (Calibration) and this file's git history.

Each (subject, distance) is a job of :mod:`jaxmocap.studies` (``--workers``, ``--ray
ADDRESS``; stored under ``OUT/runs/``, a rerun skips finished ones).  Writes
``OUT/calibration.json`` (default ``results/calibration``) from the stored results and
prints the table.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

import jaxmocap as jm
from jaxmocap.body import ANGLE_INDEX, ANGLE_MAX_RAD, ANGLE_MIN_RAD
from jaxmocap.calibrate import MIRRORED_ARM_ANGLES, START_POSES, CalibrationConfig, calibrate, size_scale, trunk_model
from jaxmocap.serialize import from_json

SEGMENTS = {
    "l_upper_arm": ("l_shoulder", "l_elbow"),
    "r_upper_arm": ("r_shoulder", "r_elbow"),
    "l_forearm": ("l_elbow", "l_wrist"),
    "r_forearm": ("r_elbow", "r_wrist"),
    "shoulders": ("l_shoulder", "r_shoulder"),
    "trunk": ("vl5", "skullbase"),
}


def lengths(joints):
    ix = {n: i for i, n in enumerate(jm.JOINT_NAMES)}
    return {k: float(np.linalg.norm(joints[ix[a]] - joints[ix[b]])) for k, (a, b) in SEGMENTS.items()}


def relative_arm_error(j_est, j_true, scale=1.0):
    """Mean distance (mm) of the elbows and wrists relative to their shoulders; with
    ``scale`` (the estimate's overall size over the truth's) the estimate's offsets are
    divided by it first: the error left by pose and proportions, without the size prior's."""
    ix = {n: i for i, n in enumerate(jm.JOINT_NAMES)}
    errs = []
    for side in "lr":
        s = ix[f"{side}_shoulder"]
        for j in ("elbow", "wrist"):
            k = ix[f"{side}_{j}"]
            errs.append(np.linalg.norm((j_est[k] - j_est[s]) / scale - (j_true[k] - j_true[s])))
    return float(np.mean(errs))


def size_prior_depth_error_pct(subject) -> float:
    """The depth error (% of the distance) that the size prior alone implies: the
    calibration keeps the overall size (``calibrate.size_scale``: the geometric-mean
    length scale of the eight segments) at 1, so a subject whose own is s is placed at
    distance / s."""
    s = float(size_scale(subject_shape(subject)))
    return 100.0 * (1.0 / s - 1.0)


def subject_shape(subject) -> np.ndarray:
    """The model's (8, 3) shape scales closest to an avatar subject: its bone lengths and
    limb radii over the default's (a diagnostic: the surfaces still differ)."""
    p, d = subject.proportions_mm(), jm.Proportions()
    s = np.ones((8, 3))
    s[0, 0] = p.skullbase_height / d.skullbase_height
    s[0, 1:] = p.shoulder_half_width / d.shoulder_half_width
    s[1, :] = p.head_half_height / d.head_half_height
    for up, fo, ha in ((2, 3, 4), (5, 6, 7)):
        s[up, 0] = p.upper_arm_length / d.upper_arm_length
        s[up, 1:] = p.upper_arm_radius / d.upper_arm_radius
        s[fo, 0] = p.forearm_length / d.forearm_length
        s[fo, 1:] = p.forearm_radius / d.forearm_radius
        s[ha, :] = p.hand_length / d.hand_length
    return s


#: the "bent" first pose (degrees, the left arm; the right arm mirrored): arms a little away
#: from the body, upper arms turned inwards and elbows bent, so that the elbow shows in the
#: image (with the arms hanging nearly straight, as the gestures start, a silhouette does
#: not show where the elbow lies along the arm)
BENT_POSE_DEG = dict(shoulder_abduct=40.0, shoulder_twisting=-50.0, elbow_flexion=-75.0, shoulder_flexion=-5.0)

#: first poses other than the gesture's own: (the left arm's angles in degrees, the
#: CalibrationConfig.start_pose the subject is told to take: "cactus" tells the
#: calibration, "bent" does not)
FIRST_POSES = {"bent": (BENT_POSE_DEG, "hanging"), "cactus": (START_POSES["cactus"], "cactus")}


def posed_first_frame(seq, subject, rng, pose_deg):
    """Re-render the sequence's first frame with the arms in ``pose_deg`` (+-5 degrees
    per angle and arm, the rest of the pose the gesture's): returns (frame, class map,
    angles, joints)."""
    from jaxmocap.body import forward_kinematics
    from jaxmocap.synth.avatar import Lighting, RenderSettings, build_avatar_mesh, render_frame, room_background

    a = np.array(seq.angles[0], np.float64)
    for side, sign in (("l", 1.0), ("r", -1.0)):
        for name, deg in pose_deg.items():
            mirrored = sign if name in MIRRORED_ARM_ANGLES else 1.0
            a[ANGLE_INDEX[f"{side}_{name}"]] = np.radians(mirrored * deg + rng.uniform(-5.0, 5.0))
    a = np.clip(a, ANGLE_MIN_RAD, ANGLE_MAX_RAD)
    t = np.array(seq.translation[0], np.float64)
    p = subject.proportions_mm()
    kin = forward_kinematics(jnp.asarray(a, jnp.float32), jnp.asarray(t, jnp.float32), None, p)
    # the whole subject in view (thesis 3.3: nothing occluded in the first frame): the
    # sequence's framing puts the head near the top, where raised hands leave the frame
    # (at 1 m, 5 of 6 subjects' fingertips were cut off), and the subject a little off
    # the image's centre.  Centre the elbows horizontally, then move the subject down
    # until the fingertips (the hand's length beyond the wrist, along the forearm) are
    # FIRST_FRAME_MARGIN of the height inside the top edge
    ix = {n: i for i, n in enumerate(jm.JOINT_NAMES)}
    j = np.asarray(kin.joints_cam_mm, np.float64)
    elbows = j[[ix["l_elbow"], ix["r_elbow"]]]
    u_mid = float(np.mean(seq.camera.cx + seq.camera.fx * elbows[:, 0] / elbows[:, 2]))
    t[0] += (seq.camera.cx - u_mid) * float(elbows[:, 2].mean()) / seq.camera.fx
    kin = forward_kinematics(jnp.asarray(a, jnp.float32), jnp.asarray(t, jnp.float32), None, p)
    j = np.asarray(kin.joints_cam_mm, np.float64)
    tips = []
    for side in "lr":
        w, e = j[ix[f"{side}_wrist"]], j[ix[f"{side}_elbow"]]
        tips.append(w + p.hand_length * (w - e) / np.linalg.norm(w - e))
    tips = np.array(tips)
    v_tip = seq.camera.cy + seq.camera.fy * tips[:, 1] / tips[:, 2]
    shift_px = FIRST_FRAME_MARGIN * seq.camera.height - float(v_tip.min())
    if shift_px > 0:
        t[1] += shift_px * float(tips[np.argmin(v_tip), 2]) / seq.camera.fy
        kin = forward_kinematics(jnp.asarray(a, jnp.float32), jnp.asarray(t, jnp.float32), None, p)
    settings = RenderSettings()
    s = int(settings.supersample)
    bg = room_background(seq.camera.width * s, seq.camera.height * s, 0)
    r = render_frame(build_avatar_mesh(subject, settings), subject, np.asarray(kin.R_cam_segment, np.float64),
                     np.asarray(kin.t_cam_segment_mm, np.float64), seq.camera, bg, Lighting(), settings)
    frame = np.clip(np.rint(r.image_bgr), 0, 255).astype(np.uint8)
    return frame, r.class_map, a, t, np.asarray(kin.joints_cam_mm, np.float64)


#: posed first frames keep the fingertips this fraction of the image height inside the top
FIRST_FRAME_MARGIN = 0.04


def size_matched(subject):
    """The same subject scaled as a whole so that its overall size is the size prior's
    (``calibrate.size_scale`` of its shape is 1): its proportions, and so their +-15 %
    per segment, are kept; only the depth/size ambiguity, which no single view
    resolves, is taken away."""
    s = float(size_scale(subject_shape(subject)))
    base = subject.base
    scaled = dataclasses.replace(base, **{f.name: getattr(base, f.name) / s for f in dataclasses.fields(base)})
    return dataclasses.replace(subject, base=scaled)


def run_one(subject_seed, distance, observations, size, first_pose="gesture", model=None, config=None,
            prior_size=False):
    from jaxmocap.synth import AvatarSubject, make_sequence

    model = jm.default_model() if model is None else model
    config = config or CalibrationConfig()
    subject = AvatarSubject.random(subject_seed) if subject_seed >= 0 else AvatarSubject()
    if prior_size:
        subject = size_matched(subject)
    seq = make_sequence("raising_arms", seed=subject_seed + 100, n_frames=1, width=size[0], height=size[1],
                        subject=subject, distance_mm=distance)
    frame, class_map, angles_true, j_true = seq.frames[0], seq.class_maps[0], seq.angles[0], seq.joints[0]
    t_true = np.asarray(seq.translation[0], np.float64)
    if first_pose != "gesture":
        pose_deg, start_pose = FIRST_POSES[first_pose]
        frame, class_map, angles_true, t_true, j_true = posed_first_frame(seq, subject, np.random.default_rng(subject_seed),
                                                                          pose_deg)
        config = dataclasses.replace(config, start_pose=start_pose)
    if observations == "model":
        # the model's own rendering at the subject's proportions: the model can take the
        # subject's shape exactly, so what is left is the search and the size prior
        from jaxmocap.render import render_labels

        sh = jnp.asarray(subject_shape(subject), jnp.float32)
        a_, t_ = jnp.asarray(angles_true, jnp.float32), jnp.asarray(t_true, jnp.float32)
        obs = jm.observation_from_class_map(np.asarray(render_labels(a_, t_, model=model,
                                                                     camera=seq.camera, shape=sh)))
        j_true = np.asarray(jm.joints_cam_mm(a_, t_, sh))
    elif observations == "ideal":
        obs = jm.observation_from_class_map(class_map)
    else:
        fe = jm.Frontend()
        fe.learn(seq.background, frame)
        obs = fe.observe(frame)
    t = time.perf_counter()
    shape, (a, tr), report = calibrate(obs, camera=seq.camera, model=model, config=config)
    secs = time.perf_counter() - t
    j_est = np.asarray(jm.joints_cam_mm(jnp.asarray(a, jnp.float32), jnp.asarray(tr, jnp.float32),
                                        jnp.asarray(shape, jnp.float32)))
    # F at the true pose with the default shape and with the subject's own proportions:
    # if the calibration ends below the latter with wrong lengths, F prefers a wrong shape
    a_true_b, t_true_b = jnp.asarray(angles_true[None], jnp.float32), jnp.asarray(t_true[None], jnp.float32)
    cal_model = trunk_model(model, config.trunk_below_vl5_mm)  # the model the calibration's F uses
    F_true = [float(jm.evaluate_poses(a_true_b, t_true_b, obs, model=cal_model, camera=seq.camera,
                                      shape=jnp.asarray(sh, jnp.float32))[0][0])
              for sh in (np.ones((8, 3)), subject_shape(subject))]
    L_est, L_true = lengths(j_est), lengths(j_true)
    len_err = {k: 100.0 * (L_est[k] / L_true[k] - 1.0) for k in L_est}
    scale = np.exp(np.mean([np.log(L_est[k] / L_true[k]) for k in L_est]))
    prop_err = {k: 100.0 * (L_est[k] / (scale * L_true[k]) - 1.0) for k in L_est}
    depth_true = float(t_true[2])
    return dict(
        subject_seed=subject_seed, distance_mm=distance, first_pose=first_pose, subject=subject.scales(), seconds=secs,
        length_err_pct=len_err, proportion_err_pct=prop_err, global_scale=float(scale),
        depth_est_mm=float(tr[2]), depth_true_mm=depth_true, depth_err_mm=float(tr[2] - depth_true),
        depth_err_pct=100.0 * float(tr[2] - depth_true) / depth_true,
        arm_err_rel_shoulders_mm=relative_arm_error(j_est, j_true),
        arm_err_scale_free_mm=relative_arm_error(j_est, j_true, scale),
        size_prior_depth_err_pct=size_prior_depth_error_pct(subject), residual=report["residual_final"],
        F_true_pose_default_shape=F_true[0], F_true_pose_subject_shape=F_true[1],
        joints_outside_frame=report["joints_outside_frame"], parts_at_frame_border=report["parts_at_frame_border"],
        shape_est=np.asarray(shape).tolist(), shape_subject=subject_shape(subject).tolist(),
    )


def calibration_config(d: dict) -> CalibrationConfig:
    """A CalibrationConfig from its JSON form (``jaxmocap.serialize``): the steps'
    configs as objects of their fields, the shape search's chosen by its ``"kind"``
    ("simplex" or "population"; null: none)."""
    return from_json(CalibrationConfig, d, "--config")


def calibration_job(subject_seed: int, distance_mm: float, observations: str, size: list, first_pose: str,
                    config: dict, prior_size: bool) -> dict:
    """A study job: one subject at one distance; a failed calibration is a result too."""
    try:
        return run_one(subject_seed, distance_mm, observations, tuple(size), first_pose, None,
                       calibration_config(config), prior_size)
    except Exception as e:
        return dict(subject_seed=subject_seed, distance_mm=distance_mm, error=f"{type(e).__name__}: {e}")


def main(argv=None):
    from jaxmocap import studies
    from jaxmocap.serialize import to_json

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--subjects", type=int, default=6)
    ap.add_argument("--distances", default="1000,1250,1500,1750,2000")
    ap.add_argument("--observations", choices=("ideal", "frontend", "model"), default="ideal",
                    help="ideal: the avatar's true class maps (calibration alone); frontend: segmented frames; "
                         "model: the model's own label maps at the subject's proportions (no model mismatch)")
    ap.add_argument("--size", default="160x120")
    ap.add_argument("--first-pose", choices=("gesture",) + tuple(FIRST_POSES), default="gesture",
                    help="gesture: the gestures' start pose (arms hanging, elbows a little bent towards the camera); "
                         "bent: elbows bent, forearms turned inwards (BENT_POSE_DEG); cactus: upper arms sideways, "
                         "forearms up, in the image plane (START_POSES['cactus']; the calibration is told)")
    ap.add_argument("--config", default="{}",
                    help="CalibrationConfig as JSON (calibration_config), e.g. '{\"shape\": {\"kind\": \"population\"}}'")
    ap.add_argument("--prior-size", action="store_true",
                    help="scale each subject as a whole to the size prior's overall size (size_matched): the "
                         "proportions still differ by up to +-15 %% per segment, the depth/size ambiguity is gone")
    ap.add_argument("--trunk-below-vl5", type=float, default=None,
                    help="CalibrationConfig.trunk_below_vl5_mm: the calibration's model's trunk reaches this far "
                         "below vl5 (mm; default: the model's own, 320)")
    ap.add_argument("--out", default="results/calibration")
    studies.add_arguments(ap)
    args = ap.parse_args(argv)
    config = calibration_config(json.loads(args.config))
    if args.trunk_below_vl5 is not None:
        config = dataclasses.replace(config, trunk_below_vl5_mm=args.trunk_below_vl5)
    size = [int(v) for v in args.size.split("x")]
    jobs = [studies.Job(f"s{s}_d{int(d)}", "calibration:calibration_job",
                        dict(subject_seed=s, distance_mm=d, observations=args.observations, size=size,
                             first_pose=args.first_pose, config=to_json(config), prior_size=args.prior_size),
                        path=(str(Path(__file__).resolve().parent),))
            for s in range(args.subjects) for d in (float(v) for v in args.distances.split(","))]
    rows = [rec["result"] for rec in studies.run_from_args(jobs, args.out, args)]
    for r in rows:
        s, d = r["subject_seed"], r["distance_mm"]
        if "error" in r:
            print(f"subject {s} at {d:.0f} mm: FAILED {r['error']}")
            continue
        le = np.abs(list(r["length_err_pct"].values()))
        print(f"subject {s} at {d:5.0f} mm: lengths |err| mean {le.mean():4.1f} % max {le.max():4.1f} %, "
              f"depth {r['depth_err_mm']:+6.0f} mm ({r['depth_err_pct']:+5.1f} %), arms rel. shoulders "
              f"{r['arm_err_rel_shoulders_mm']:5.1f} mm, F {r['residual']:.3f} (true pose: {r['F_true_pose_default_shape']:.3f} "
              f"default shape, {r['F_true_pose_subject_shape']:.3f} own proportions), {r['seconds']:.1f} s")
    ok = [r for r in rows if "error" not in r]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    summary = {}
    if ok:
        le = np.array([list(r["length_err_pct"].values()) for r in ok])
        pe = np.array([list(r["proportion_err_pct"].values()) for r in ok])
        de = np.array([r["depth_err_pct"] for r in ok])
        ae = np.array([r["arm_err_rel_shoulders_mm"] for r in ok])
        summary = dict(
            n=len(ok), failed=len(rows) - len(ok),
            length_abs_err_pct_mean=float(np.abs(le).mean()), length_abs_err_pct_median=float(np.median(np.abs(le))),
            length_within_5pct=float((np.abs(le) <= 5).mean()),
            proportion_abs_err_pct_mean=float(np.abs(pe).mean()),
            depth_abs_err_pct_mean=float(np.abs(de).mean()), depth_within_5pct=float((np.abs(de) <= 5).mean()),
            depth_abs_err_mm_mean=float(np.mean([abs(r["depth_err_mm"]) for r in ok])),
            arm_err_mm_mean=float(ae.mean()), arm_within_30mm=float((ae <= 30).mean()),
            per_segment_abs_err_pct={k: float(np.abs(le[:, i]).mean()) for i, k in enumerate(SEGMENTS)},
            arm_err_scale_free_mm_mean=float(np.mean([r["arm_err_scale_free_mm"] for r in ok])),
            size_prior_depth_abs_err_pct_mean=float(np.mean([abs(r["size_prior_depth_err_pct"]) for r in ok])),
        )
        by_d = {}
        for d in sorted({r["distance_mm"] for r in ok}):
            rr = [r for r in ok if r["distance_mm"] == d]
            by_d[str(int(d))] = dict(
                length_abs_err_pct=float(np.mean([np.abs(list(r["length_err_pct"].values())).mean() for r in rr])),
                proportion_abs_err_pct=float(np.mean([np.abs(list(r["proportion_err_pct"].values())).mean() for r in rr])),
                size_prior_depth_err_pct=float(np.mean([abs(r["size_prior_depth_err_pct"]) for r in rr])),
                arm_err_scale_free_mm=float(np.mean([r["arm_err_scale_free_mm"] for r in rr])),
                depth_err_pct=float(np.mean([abs(r["depth_err_pct"]) for r in rr])),
                depth_err_mm=float(np.mean([abs(r["depth_err_mm"]) for r in rr])),
                arm_err_mm=float(np.mean([r["arm_err_rel_shoulders_mm"] for r in rr])),
                wrists_outside=int(sum(any("wrist" in j for j in r["joints_outside_frame"]) for r in rr)), n=len(rr),
            )
        summary["by_distance"] = by_d
        print("\n| distance (mm) | segment length error (%) | proportions alone (%) | depth error (mm) | depth error (%) "
              "| size prior alone (%) | elbows+wrists rel. shoulders (mm) | same, size removed (mm) | wrists outside the frame |")
        print("|---|---|---|---|---|---|---|---|---|")
        for d, v in by_d.items():
            print(f"| {d} | {v['length_abs_err_pct']:.1f} | {v['proportion_abs_err_pct']:.1f} | {v['depth_err_mm']:.0f} | "
                  f"{v['depth_err_pct']:.1f} | {v['size_prior_depth_err_pct']:.1f} | {v['arm_err_mm']:.1f} | "
                  f"{v['arm_err_scale_free_mm']:.1f} | {v['wrists_outside']}/{v['n']} |")
        print("\nper segment, mean |length error| (%): " + ", ".join(
            f"{k} {v:.1f}" for k, v in summary["per_segment_abs_err_pct"].items()))
        print(f"\nall: lengths within 5 %: {100 * summary['length_within_5pct']:.0f} % of segments "
              f"(mean |err| {summary['length_abs_err_pct_mean']:.1f} %, proportions alone {summary['proportion_abs_err_pct_mean']:.1f} %); "
              f"depth within 5 %: {100 * summary['depth_within_5pct']:.0f} % of subjects; arms within 30 mm: "
              f"{100 * summary['arm_within_30mm']:.0f} % (mean {summary['arm_err_mm_mean']:.1f} mm, size removed "
              f"{summary['arm_err_scale_free_mm_mean']:.1f} mm); the size prior alone implies a mean depth error of "
              f"{summary['size_prior_depth_abs_err_pct_mean']:.1f} %; failed {summary['failed']}")
    (out / "calibration.json").write_text(json.dumps(dict(args=vars(args), summary=summary, rows=rows), indent=2))
    print(f"wrote {out / 'calibration.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
