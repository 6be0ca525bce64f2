"""Thesis Figure 3-6 / Table 3-1: background subtraction under an abrupt sunlight change.

    python experiments/illumination.py [--gesture raising_arms] [--seed 0] [--n-frames 165]

A synthetic sequence with ``illumination_change=True`` (warm window sunlight switched on
half-way); the three background methods of :mod:`jaxmocap.frontend` (ours: gradient
orientation + chrominance; the naive RGB difference; OpenCV's MOG2), each followed by the
same opening and closing, run over every frame in order (MOG2 adapts as it goes; it
runs with the front end's default rate and with OpenCV's automatic rate).
Foreground precision and recall against the true class maps (foreground = class != 0),
pooled over the frames before the change, the frames after it, and the first 10 frames
after it; the per-frame time of each method (median); and a sweep of our model's
chrominance floor ``min_chroma_std``.  Writes
``results/illumination/{illumination.json, illumination.csv, figure_3_6.png,
precision_recall.png}`` and prints the table.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from jaxmocap.frontend import BackgroundMethod, Frontend, FrontendConfig

THESIS_MS = {BackgroundMethod.RGB_DIFFERENCE: 0.11, BackgroundMethod.MOG2: 0.46, BackgroundMethod.GRADIENT_CHROMA: 2.10}
LABEL = {BackgroundMethod.GRADIENT_CHROMA: "ours (gradient + chroma)", BackgroundMethod.RGB_DIFFERENCE: "RGB difference",
         BackgroundMethod.MOG2: "MOG2 (Zivkovic GMM)"}
JUST_AFTER = 10
CHROMA_FLOORS = (2.0, 3.0, 4.0, 5.0)
LUMINANCE_THRESHOLDS = (0.0, 0.05, 0.1, 0.15, 0.2, 0.3)


def run_method(cfg, seq, face_box=None):
    fe = Frontend(cfg).learn(seq.background, seq.frames[0], face_box=face_box, next_frames=seq.frames[1:25])
    masks, times = [], []
    for frame in seq.frames:
        t = time.perf_counter()
        masks.append(fe.foreground(frame))
        times.append(time.perf_counter() - t)
    return np.stack(masks), np.array(times), fe.learned.face_box


def pooled(masks, truth, idx):
    m, t = masks[idx], truth[idx]
    tp = float((m & t).sum())
    return {"precision": tp / max(float(m.sum()), 1.0), "recall": tp / max(float(t.sum()), 1.0),
            "false_positive_fraction_of_background": float((m & ~t).sum()) / max(float((~t).sum()), 1.0)}


def per_frame(masks, truth):
    tp = (masks & truth).sum(axis=(1, 2)).astype(float)
    return tp / np.maximum(masks.sum(axis=(1, 2)), 1), tp / np.maximum(truth.sum(axis=(1, 2)), 1)


def figure(seq, k, masks, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    before, after = k - 2, min(k + 2, seq.n_frames - 1)
    methods = [BackgroundMethod.RGB_DIFFERENCE, BackgroundMethod.MOG2, BackgroundMethod.GRADIENT_CHROMA]
    fig, axes = plt.subplots(2, 5, figsize=(12.5, 4.4))
    for row, i in enumerate((before, after)):
        panels = [(seq.background[0][..., ::-1], "background"), (seq.frames[i][..., ::-1], f"input (frame {i})")]
        panels += [(masks[m][i], LABEL[m]) for m in methods]
        for ax, (img, title) in zip(axes[row], panels):
            ax.imshow(img, cmap="gray", vmin=0, vmax=1) if img.ndim == 2 else ax.imshow(img)
            ax.set_title(title, fontsize=9)
            ax.set_xticks([])
            ax.set_yticks([])
        axes[row, 0].set_ylabel("before" if row == 0 else "after", fontsize=10)
    fig.suptitle(f"Figure 3-6 (reproduced): sunlight change at frame {k}", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def curves(k, truth, masks, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6), sharex=True)
    for m, mk in masks.items():
        p, r = per_frame(mk, truth)
        axes[0].plot(p, label=LABEL[m])
        axes[1].plot(r, label=LABEL[m])
    for ax, name in zip(axes, ("precision", "recall")):
        ax.axvline(k, color="k", lw=0.8, ls="--")
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("frame")
        ax.set_ylabel(name)
    axes[0].legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gesture", default="raising_arms")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n-frames", type=int, default=165)
    ap.add_argument("--out", default="results/illumination")
    args = ap.parse_args(argv)
    from jaxmocap.synth import make_sequence

    seq = make_sequence(args.gesture, seed=args.seed, n_frames=args.n_frames, illumination_change=True)
    k = seq.meta.get("illumination_change_frame")
    if k is None:
        raise SystemExit("the sequence has no illumination_change_frame in its meta")
    truth = np.asarray(seq.class_maps) != 0
    sets = {"before": np.arange(0, k), "after": np.arange(k, seq.n_frames),
            f"first {JUST_AFTER} after": np.arange(k, min(k + JUST_AFTER, seq.n_frames))}
    variants = [
        (LABEL[BackgroundMethod.GRADIENT_CHROMA], FrontendConfig(), BackgroundMethod.GRADIENT_CHROMA),
        (LABEL[BackgroundMethod.RGB_DIFFERENCE], FrontendConfig(background_method=BackgroundMethod.RGB_DIFFERENCE),
         BackgroundMethod.RGB_DIFFERENCE),
        (LABEL[BackgroundMethod.MOG2] + f", rate {FrontendConfig().mog2_learning_rate:g}",
         FrontendConfig(background_method=BackgroundMethod.MOG2), BackgroundMethod.MOG2),
        ("MOG2, OpenCV auto rate", FrontendConfig(background_method=BackgroundMethod.MOG2, mog2_learning_rate=-1.0), None),
    ]
    sweep = [(f"ours, chroma floor {v:g}", FrontendConfig(min_chroma_std=v), None) for v in CHROMA_FLOORS]
    sweep += [(f"ours, luminance threshold {v:g}", FrontendConfig(luminance_threshold=v), None)
              for v in LUMINANCE_THRESHOLDS]
    masks, rows, face_box = {}, [], None
    for label, cfg, key in variants + sweep:
        mk, times, face_box = run_method(cfg, seq, face_box)
        if key is not None:
            masks[key] = mk
        row = {"variant": label, "method": cfg.background_method.value, "ms_per_frame_median": 1e3 * float(np.median(times)),
               "thesis_ms_160x120": THESIS_MS[cfg.background_method] if key is not None else None,
               "min_chroma_std": cfg.min_chroma_std, "luminance_threshold": cfg.luminance_threshold,
               "mog2_learning_rate": cfg.mog2_learning_rate}
        for name, idx in sets.items():
            for kk, v in pooled(mk, truth, idx).items():
                row[f"{name}_{kk}"] = v
        rows.append(row)

    print(f"{args.gesture}, {seq.frames.shape[2]}x{seq.frames.shape[1]}, {seq.n_frames} frames, sunlight change at frame {k}"
          f"; foreground precision P and recall R pooled over frames")
    header = (f"{'method':34s}{'P before':>9s}{'R before':>9s}{'P after':>9s}{'R after':>9s}"
              f"{'P 1st10':>9s}{'R 1st10':>9s}{'ms/frame':>10s}{'thesis ms':>10s}")
    for title, block in (("Table 3-1 / Figure 3-6", rows[: len(variants)]), ("chroma floor and luminance sweeps (ours)", rows[len(variants):])):
        print(title)
        print(header)
        for r in block:
            t = r["thesis_ms_160x120"]
            print(f"{r['variant']:34s}{r['before_precision']:9.3f}{r['before_recall']:9.3f}{r['after_precision']:9.3f}"
                  f"{r['after_recall']:9.3f}{r[f'first {JUST_AFTER} after_precision']:9.3f}"
                  f"{r[f'first {JUST_AFTER} after_recall']:9.3f}{r['ms_per_frame_median']:10.3f}"
                  f"{(f'{t:.2f}' if t else ''):>10s}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "illumination.json").write_text(json.dumps(
        {"args": vars(args), "change_frame": k, "illumination": seq.meta.get("illumination"), "face_box": face_box,
         "results": rows, "frontend_configs": {label: dataclasses.asdict(cfg) for label, cfg, _ in variants + sweep}},
        indent=2, default=str))
    with open(out / "illumination.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    figure(seq, k, masks, out / "figure_3_6.png")
    curves(k, truth, masks, out / "precision_recall.png")
    print(f"wrote {out}/illumination.json, illumination.csv, figure_3_6.png, precision_recall.png")


if __name__ == "__main__":
    sys.exit(main())
