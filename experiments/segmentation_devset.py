"""Per-class segmentation quality on the development set: the front end's labels
(head, arms, clothes) and silhouette against the true class maps, at the working size
(160x120), over the frames a tracker would see (from the frame where the face search
starts tracking), with front-end settings swept on the validation clips.

    python experiments/segmentation_devset.py [--devset data/devset] [--split validation]
        [--set open_px=1 --set min_chroma_std=3,4] [--step 8] [--out results/segmentation_devset]

Each ``--set NAME=V1,V2`` sweeps one :class:`jaxmocap.FrontendConfig` field (the others
at their defaults, every combination of the values given); the defaults are always
measured.  Per clip: the IoU of each class pooled over every ``--step``-th frame, what
found the face (the detector or the silhouette's head), and where the true arm and
clothes pixels went (outside the silhouette; inside it but unlabelled).  The clips'
mean IoU per class is the table; choose settings on ``--split validation``, report them
on ``--split test``.  The true maps call hair and neck head, the thesis's front end
calls head only the skin inside the face's ellipse.

Each (settings, clip) is a job of :mod:`jaxmocap.studies` (``--workers``, ``--ray
ADDRESS``; stored under ``OUT/runs/SPLIT/``, a rerun skips finished ones); the table
``OUT/SPLIT.json`` is made from the stored results.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
from pathlib import Path

import numpy as np

CLASSES = ("head", "arms", "clothes")


def start_frontend(seq, config, working_size=(160, 120)):
    """The front end as a tracker starts it (face searched at the frames' own size, the
    silhouette's head after ``silhouette_face_after`` frames): (frontend, start frame,
    working camera), or (None, None, camera) when no frame within the tracker's search
    starts."""
    import jaxmocap as jm
    from jaxmocap.frontend import Frontend, FrontendError
    from jaxmocap.track import resize_to, working_camera

    wc = working_camera(seq.camera, working_size)
    fe = Frontend(config).learn_background(np.stack([resize_to(b, wc) for b in seq.background]))
    for k in range(min(seq.n_frames, jm.TrackerConfig().start_search_frames)):
        full = seq.frames[k]
        work = resize_to(full, wc)
        box = fe.find_face(work, full_resolution=None if work is full else full)
        if box is not None:
            try:
                fe.learn_subject(work, box, index=k)
                return fe, k, wc
            except FrontendError:
                continue
    return None, None, wc


def clip_quality(seq, config, step: int) -> dict:
    """IoU per class and of the silhouette, pooled over the clip's sampled frames."""
    import cv2

    from jaxmocap.track import resize_to

    fe, start, wc = start_frontend(seq, config)
    if fe is None:
        return dict(started=False)
    inter, union = np.zeros(4), np.zeros(4)
    lost = np.zeros(4)  # arms outside the silhouette, arms unlabelled in it, the same for clothes
    n_true = np.zeros(2)
    for t in range(start, seq.n_frames, step):
        r = fe.process(resize_to(seq.frames[t], wc))
        truth = cv2.resize(np.asarray(seq.class_maps[t], np.uint8), (wc.width, wc.height),
                           interpolation=cv2.INTER_NEAREST)
        for i, c in enumerate((1, 2, 3)):
            a, b = r.labels == c, truth == c
            inter[i] += (a & b).sum()
            union[i] += (a | b).sum()
        a, b = r.foreground, truth > 0
        inter[3] += (a & b).sum()
        union[3] += (a | b).sum()
        for j, c in enumerate((2, 3)):
            t_c = truth == c
            n_true[j] += t_c.sum()
            lost[2 * j] += (t_c & ~r.foreground).sum()
            lost[2 * j + 1] += (t_c & r.foreground & (r.labels == 0)).sum()
    iou = inter / np.maximum(union, 1)
    return dict(started=True, start_frame=int(start), face_source=fe.face_source,
                **{f"iou_{n}": float(v) for n, v in zip(CLASSES + ("foreground",), iou)},
                arms_outside_silhouette=float(lost[0] / max(n_true[0], 1)),
                arms_unlabelled=float(lost[1] / max(n_true[0], 1)),
                clothes_outside_silhouette=float(lost[2] / max(n_true[1], 1)),
                clothes_unlabelled=float(lost[3] / max(n_true[1], 1)))


def parse_sets(items) -> list[dict]:
    """``NAME=V1,V2`` items -> every combination as a dict of FrontendConfig fields."""
    import jaxmocap as jm

    fields = {f.name: f for f in dataclasses.fields(jm.FrontendConfig)}
    axes = []
    for item in items:
        name, _, values = item.partition("=")
        if name not in fields:
            raise SystemExit(f"--set {item}: FrontendConfig has no field {name!r}")
        default = getattr(jm.FrontendConfig(), name)
        cast = type(default)
        axes.append([(name, cast(v)) for v in values.split(",")])
    return [dict(c) for c in itertools.product(*axes)] if axes else []


def clip_job(path: str, settings: dict, step: int) -> dict:
    """A study job: one clip's segmentation quality under FrontendConfig fields ``settings``."""
    import jaxmocap as jm

    return clip_quality(jm.load_sequence(path), dataclasses.replace(jm.FrontendConfig(), **settings), step)


def main(argv=None):
    from jaxmocap import studies

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--devset", default="data/devset")
    p.add_argument("--split", default="validation", choices=("validation", "test", "all"))
    p.add_argument("--set", action="append", default=[], metavar="NAME=V1,V2")
    p.add_argument("--step", type=int, default=8, help="every N-th frame of each clip")
    p.add_argument("--out", default="results/segmentation_devset")
    studies.add_arguments(p)
    args = p.parse_args(argv)

    manifest = json.loads((Path(args.devset) / "manifest.json").read_text())
    clips = [e for e in manifest["clips"] if args.split in ("all", e["split"])]
    variants = [{}] + parse_sets(args.set)
    out = Path(args.out)
    labels = [", ".join(f"{k}={val}" for k, val in v.items()) or "defaults" for v in variants]
    prefixes = [f"{args.split}/{label.replace(', ', '+')}/" for label in labels]  # each variant's job names
    here = (str(Path(__file__).resolve().parent),)
    jobs = [studies.Job(prefix + e["name"],
                        "segmentation_devset:clip_job",
                        dict(path=str(Path(args.devset) / "clips" / f"{e['name']}.npz"), settings=v, step=args.step),
                        path=here)
            for v, prefix in zip(variants, prefixes) for e in clips]
    recs = {r["name"]: r["result"] for r in studies.run_from_args(jobs, out, args)}
    rows = []
    for v, label, prefix in zip(variants, labels, prefixes):
        per_clip = {e["name"]: recs[prefix + e["name"]] for e in clips if prefix + e["name"] in recs}
        started = [q for q in per_clip.values() if q["started"]]
        if not started:
            print(f"{label:40s} no clip started")
            continue
        mean = {k: float(np.mean([q[k] for q in started])) for k in started[0] if k.startswith(("iou", "arms", "clothes"))}
        rows.append(dict(settings=v, label=label, started=len(started), clips=len(clips), mean=mean, per_clip=per_clip))
        print(f"{label:40s} started {len(started)}/{len(clips)}  IoU head {mean['iou_head']:.3f}  arms "
              f"{mean['iou_arms']:.3f}  clothes {mean['iou_clothes']:.3f}  silhouette {mean['iou_foreground']:.3f}  "
              f"arms outside the silhouette {mean['arms_outside_silhouette']:.3f}", flush=True)
    (out / f"{args.split}.json").write_text(json.dumps(rows, indent=1) + "\n")
    base = rows[0]
    print("\nper clip (defaults): clip, face source, start, IoU head / arms / clothes / silhouette")
    for name, q in base["per_clip"].items():
        if q["started"]:
            print(f"  {name:34s} {q['face_source']:10s} {q['start_frame']:3d}  {q['iou_head']:.2f} / {q['iou_arms']:.2f}"
                  f" / {q['iou_clothes']:.2f} / {q['iou_foreground']:.2f}")
        else:
            print(f"  {name:34s} did not start")


if __name__ == "__main__":
    main()
