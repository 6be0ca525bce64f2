"""The background model's new-edge rule: ``FrontendConfig.new_edge_gradient`` swept on
the development set's validation clips, the GRETA-style four and the sunlight sequence.

    python experiments/background_edges.py [--devset data/devset] [--values 0,2.5,4,6]

The thesis's model calls a pixel background where its gradient orientation or its
chrominance matches the empty scene's (3.12); where the empty scene is flat, orientation
gives no evidence and chrominance alone decides, so a skin-coloured face in front of a
wall of skin-like colour, or a grey shirt in front of a grey wall, vanishes from the
silhouette.  The rule adds an edge at least ``new_edge_gradient`` strong (grey levels /
px of the Deriche gradient) where the empty scene's mean gradient is below
``min_gradient``: something with an outline is there (0 turns it off).  Measured: the
foreground's IoU against the true class maps at the working size (160x120) on every
tenth frame of each clip, pooled per clip and averaged over clips; on the sunlight
sequence of ``experiments/illumination.py`` the precision and recall before and after
the light changes.  Choose on the validation clips (``--split validation``, the
default), report on the test clips.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def foreground_iou(seq, config, step: int = 10) -> float:
    """Pooled IoU of the front end's silhouette (at 160x120) against the true one."""
    import jaxmocap as jm
    from jaxmocap.frontend import Frontend
    from jaxmocap.track import resize_to

    wc = jm.camera.working_camera(seq.camera, (160, 120))
    fe = Frontend(config).learn_background(np.stack([resize_to(b, wc) for b in seq.background]))
    inter = union = 0
    s = seq.camera.width // wc.width
    for k in range(0, seq.n_frames, step):
        fg = fe.foreground(resize_to(seq.frames[k], wc))
        truth = np.asarray(seq.class_maps[k])[::s, ::s] > 0
        inter += int((fg & truth).sum())
        union += int((fg | truth).sum())
    return inter / max(union, 1)


def illumination(config) -> dict:
    """Precision and recall of the silhouette before and after the sunlight switches on."""
    from jaxmocap.frontend import Frontend
    from jaxmocap.synth import make_sequence

    seq = make_sequence("joy", seed=0, n_frames=60, illumination_change=30)
    fe = Frontend(config).learn_background(seq.background)
    out = {}
    for name, frames in (("before", range(0, 30, 3)), ("after", range(30, 60, 3))):
        tp = fp = fn = 0
        for k in frames:
            fg = fe.foreground(seq.frames[k])
            truth = np.asarray(seq.class_maps[k]) > 0
            tp, fp, fn = tp + int((fg & truth).sum()), fp + int((fg & ~truth).sum()), fn + int((~fg & truth).sum())
        out[name] = dict(precision=tp / max(tp + fp, 1), recall=tp / max(tp + fn, 1))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--devset", default="data/devset")
    ap.add_argument("--split", default="validation", choices=("validation", "test", "all"))
    ap.add_argument("--values", default="0,2.5,4,6")
    ap.add_argument("--out", default="results/background_edges")
    args = ap.parse_args(argv)
    import jaxmocap as jm
    from jaxmocap.frontend import FrontendConfig
    from jaxmocap.synth import GESTURES, make_sequence

    manifest = json.loads((Path(args.devset) / "manifest.json").read_text())
    clips = [e for e in manifest["clips"] if args.split in ("all", e["split"])]
    seqs = {e["name"]: jm.load_sequence(Path(args.devset) / "clips" / f"{e['name']}.npz") for e in clips}
    greta = {g: make_sequence(g, seed=0, n_frames=60) for g in GESTURES}
    rows = []
    for v in (float(x) for x in args.values.split(",")):
        cfg = FrontendConfig(new_edge_gradient=v)
        dev = {n: foreground_iou(s, cfg) for n, s in seqs.items()}
        gr = {n: foreground_iou(s, cfg) for n, s in greta.items()}
        ill = illumination(cfg)
        row = dict(new_edge_gradient=v, devset_iou=float(np.mean(list(dev.values()))),
                   devset_worst=float(min(dev.values())), greta_iou=float(np.mean(list(gr.values()))), illumination=ill,
                   per_clip=dev)
        rows.append(row)
        print(f"new_edge_gradient {v:4.1f}: devset ({args.split}, {len(dev)} clips) foreground IoU "
              f"{row['devset_iou']:.3f} (worst {row['devset_worst']:.3f}); GRETA {row['greta_iou']:.3f}; sunlight "
              f"precision/recall before {ill['before']['precision']:.3f}/{ill['before']['recall']:.3f}, after "
              f"{ill['after']['precision']:.3f}/{ill['after']['recall']:.3f}", flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"background_edges_{args.split}.json").write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
