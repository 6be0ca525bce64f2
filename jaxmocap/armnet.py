"""The arm keypoint network: the shoulders', elbows' and wrists' image positions from the
front end's segmentation (an extension beyond the thesis).

The silhouette costs (F, D_C) barely pin where along a four-pixel-wide forearm the hand
is, and the registration, which follows the previous frame, keeps a wrong arm where the
image does not correct it; given the true image positions of the elbows and wrists the
registration's error falls by a third (experiments/README, "Where the error comes
from"). This network reads the same three-class label map the costs read (not the
pixels, so that it does not learn one renderer's look) and gives each of
:data:`jaxmocap.keypoints.KEYPOINT_JOINTS` a position and a spread; the trackers use
them through the keypoint term of :mod:`jaxmocap.keypoints`, as a detector's.

The network: six 3x3 convolutions (strides 2, 2, 1, 2; then two dilated) over the label
map at 160x120 with two coordinate channels, one skip connection back to 40x30, a
heatmap per joint whose soft-argmax is the position (integral regression) and a Laplace
scale per joint from the pooled features. It is trained by
``experiments/fit_armnet.py`` on rendered real motion (the allowed contents of the
motion dataset, none of the development set's takes) and shipped as
``jaxmocap/data/armnet.npz``; :func:`load` reads it. Written here, not taken from a
library, because the model is a few equinox layers and the shipped file must load with
the package's own dependencies.
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .keypoints import KEYPOINT_JOINTS, scale_keypoints

#: the label map's size the network reads (width, height); other sizes are resized to it
INPUT_SIZE = (160, 120)
#: the heatmaps' stride (px of the input per heatmap cell)
HEATMAP_STRIDE = 4
#: label values of the input: 1 head, 2 arms, 3 clothes, 4 silhouette without a class
N_LABELS = 4
UNLABELLED = 4
N_JOINTS = len(KEYPOINT_JOINTS)
DEFAULT_FILE = Path(__file__).parent / "data" / "armnet.npz"


class ArmNet(eqx.Module):
    """Label map (H, W) int in {0..4} at :data:`INPUT_SIZE` -> (positions (K, 2) px at
    that size, Laplace scales (K,) px)."""

    convs: tuple
    up: eqx.nn.Conv2d
    head: eqx.nn.Conv2d
    scale: eqx.nn.Linear

    def __init__(self, key, width: int = 32):
        k = jax.random.split(key, 9)
        w = width
        c = eqx.nn.Conv2d
        self.convs = (
            c(N_LABELS + 2, w // 2, 3, stride=2, padding=1, key=k[0]),  # 80x60
            c(w // 2, w, 3, stride=2, padding=1, key=k[1]),  # 40x30
            c(w, w, 3, padding=1, key=k[2]),
            c(w, 2 * w, 3, stride=2, padding=1, key=k[3]),  # 20x15
            c(2 * w, 2 * w, 3, padding=2, dilation=2, key=k[4]),
            c(2 * w, 2 * w, 3, padding=4, dilation=4, key=k[5]),
        )
        self.up = c(3 * w, w, 3, padding=1, key=k[6])
        self.head = c(w, N_JOINTS, 1, key=k[7])
        self.scale = eqx.nn.Linear(2 * w, N_JOINTS, key=k[8])

    def __call__(self, labels):
        x = encode(labels)
        x = jax.nn.relu(self.convs[0](x))
        x = jax.nn.relu(self.convs[1](x))
        skip = jax.nn.relu(self.convs[2](x))
        x = jax.nn.relu(self.convs[3](skip))
        x = jax.nn.relu(self.convs[4](x)) + x
        x = jax.nn.relu(self.convs[5](x)) + x
        pooled = jnp.mean(x, axis=(1, 2))
        x = jnp.repeat(jnp.repeat(x, 2, axis=1), 2, axis=2)[:, :skip.shape[1], :skip.shape[2]]
        x = jax.nn.relu(self.up(jnp.concatenate([x, skip], axis=0)))
        logits = self.head(x)  # (K, 30, 40)
        positions = soft_argmax(logits) * HEATMAP_STRIDE + (HEATMAP_STRIDE - 1) / 2
        scales = jax.nn.softplus(self.scale(pooled)) + 0.5
        return positions, scales


def encode(labels) -> jnp.ndarray:
    """The input planes (N_LABELS + 2, H, W): one per non-background label, then x and y
    in [-1, 1]."""
    labels = jnp.asarray(labels)
    h, w = labels.shape
    planes = (labels[None] == jnp.arange(1, N_LABELS + 1)[:, None, None]).astype(jnp.float32)
    ys, xs = jnp.meshgrid(jnp.linspace(-1, 1, h), jnp.linspace(-1, 1, w), indexing="ij")
    return jnp.concatenate([planes, xs[None], ys[None]], axis=0)


def soft_argmax(logits) -> jnp.ndarray:
    """(K, h, w) logits -> (K, 2) expected (x, y) in cells."""
    k, h, w = logits.shape
    p = jax.nn.softmax(logits.reshape(k, -1), axis=-1).reshape(k, h, w)
    x = jnp.sum(p.sum(1) * jnp.arange(w), axis=-1)
    y = jnp.sum(p.sum(2) * jnp.arange(h), axis=-1)
    return jnp.stack([x, y], axis=-1)


def save(path, net: ArmNet, info: dict) -> None:
    """The network's parameters and ``info`` (how it was trained) as one ``.npz``."""
    leaves = jax.tree_util.tree_leaves(eqx.filter(net, eqx.is_array))
    np.savez_compressed(path, info=np.array(json.dumps(info)), width=np.array(net.up.out_channels),
                        **{f"p{i:02d}": np.asarray(a) for i, a in enumerate(leaves)})


def load_info(path=DEFAULT_FILE) -> dict:
    with np.load(path) as d:
        return json.loads(str(d["info"]))


@lru_cache(maxsize=4)
def load(path=DEFAULT_FILE) -> ArmNet:
    """The network in ``path`` (default: the shipped one). Raises ValueError naming the
    problem when the file is missing or not a network of this module's shape."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"arm keypoint network: no file {path} (reinstall jaxmocap, or make one with "
                         "experiments/fit_armnet.py)")
    with np.load(path) as d:
        width = int(d["width"])
        arrays = [d[f"p{i:02d}"] for i in range(sum(k.startswith("p") for k in d.files))]
    template = ArmNet(jax.random.PRNGKey(0), width)
    params, static = eqx.partition(template, eqx.is_array)
    leaves, treedef = jax.tree_util.tree_flatten(params)
    if len(leaves) != len(arrays) or any(a.shape != b.shape for a, b in zip(leaves, arrays)):
        raise ValueError(f"arm keypoint network {path}: its arrays do not fit this version's network; "
                         "make it again with experiments/fit_armnet.py")
    params = jax.tree_util.tree_unflatten(treedef, [jnp.asarray(a) for a in arrays])
    return eqx.combine(params, static)


@eqx.filter_jit
def predict(net: ArmNet, labels) -> tuple[jnp.ndarray, jnp.ndarray]:
    """One label map (120, 160) -> positions (K, 2) px and scales (K,) px at that size."""
    return net(labels)


@eqx.filter_jit
def predict_batch(net: ArmNet, labels) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Label maps (N, 120, 160) -> positions (N, K, 2), scales (N, K)."""
    return jax.vmap(net)(labels)


def input_labels(labels, foreground) -> np.ndarray:
    """The network's input from an observation's ``labels`` (0 background, 1 head, 2
    arms, 3 clothes) and ``foreground``: 4 where the silhouette has no class, resized
    (nearest) to :data:`INPUT_SIZE`."""
    import cv2

    lab = np.asarray(labels, np.uint8).copy()
    lab[(lab == 0) & np.asarray(foreground, bool)] = UNLABELLED
    if lab.shape[::-1] != INPUT_SIZE:
        lab = cv2.resize(lab, INPUT_SIZE, interpolation=cv2.INTER_NEAREST)
    return lab.astype(np.int32)


class ArmKeypoints:
    """The shipped (or a given) network as a keypoint detector on observations: each
    joint's confidence is ``min(1, m / scale)``, with ``m`` the median scale of the
    network's held-out frames (a joint as certain as the typical one counts fully)."""

    def __init__(self, path=DEFAULT_FILE):
        self.net = load(path)
        self.median_scale_px = float(load_info(path)["median_scale_px"])

    def __call__(self, observation) -> np.ndarray:
        """(K, 3) (x px, y px, confidence) at ``observation``'s resolution."""
        pos, scale = predict(self.net, input_labels(observation.labels, observation.foreground))
        conf = np.minimum(1.0, self.median_scale_px / np.asarray(scale, np.float64))
        kp = np.concatenate([np.asarray(pos, np.float64), conf[:, None]], axis=1)
        h, w = observation.shape
        return scale_keypoints(kp, INPUT_SIZE, (w, h))
