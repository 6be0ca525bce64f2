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
scale per joint from the pooled features. The elbows and wrists also get a depth
relative to the shoulders (in arm lengths, :func:`jaxmocap.lifting.lift_targets`): a map
per joint read out under its heatmap (the heatmap held fixed for the depth's gradient),
with a Laplace scale; the silhouette's overlaps (an arm across the clothes is before
the body) and foreshortening are what it can read, and the depth lifting mixes it in
(:attr:`jaxmocap.lifting.DepthLiftingConfig.network_weight`). It is trained by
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
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .keypoints import KEYPOINT_JOINTS, scale_keypoints
from .lifting import DEPTH_JOINTS

#: the label map's size the network reads (width, height); other sizes are resized to it
INPUT_SIZE = (160, 120)
#: the heatmaps' stride (px of the input per heatmap cell)
HEATMAP_STRIDE = 4
#: label values of the input: 1 head, 2 arms, 3 clothes, 4 silhouette without a class
N_LABELS = 4
UNLABELLED = 4
N_JOINTS = len(KEYPOINT_JOINTS)
#: the keypoint row whose heatmap reads out each depth of :data:`DEPTH_JOINTS`
DEPTH_ROWS = tuple(KEYPOINT_JOINTS.index(j) for j in DEPTH_JOINTS)
DEFAULT_FILE = Path(__file__).parent / "data" / "armnet.npz"


class ArmOutput(NamedTuple):
    """What the network says about one label map: ``positions`` (K, 2) px at
    :data:`INPUT_SIZE` and their Laplace ``scales`` (K,) px, for
    :data:`jaxmocap.keypoints.KEYPOINT_JOINTS`; ``depths`` (4,) the elbows' and wrists'
    depths relative to the shoulders' midpoint in arm lengths (as
    :func:`jaxmocap.lifting.lift_targets` gives them, :data:`DEPTH_JOINTS` order) and
    their Laplace ``depth_scales`` (4,)."""

    positions: jnp.ndarray
    scales: jnp.ndarray
    depths: jnp.ndarray
    depth_scales: jnp.ndarray


class ArmNet(eqx.Module):
    """Label map (H, W) int in {0..4} at :data:`INPUT_SIZE` -> :class:`ArmOutput`."""

    convs: tuple
    up: eqx.nn.Conv2d
    head: eqx.nn.Conv2d
    scale: eqx.nn.Linear
    depth: eqx.nn.Conv2d
    depth_scale: eqx.nn.Linear

    def __init__(self, key, width: int = 32):
        k = jax.random.split(key, 9)
        kd = jax.random.split(jax.random.fold_in(key, 1), 2)  # the depth head's (the others' keys as before it)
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
        self.depth = c(w, len(DEPTH_JOINTS), 1, key=kd[0])
        self.depth_scale = eqx.nn.Linear(2 * w, len(DEPTH_JOINTS), key=kd[1])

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
        k, h, w = logits.shape
        p = jax.nn.softmax(logits.reshape(k, -1), axis=-1).reshape(k, h, w)
        positions = _expectation(p) * HEATMAP_STRIDE + (HEATMAP_STRIDE - 1) / 2
        scales = jax.nn.softplus(self.scale(pooled)) + 0.5
        # each depth is its own map read out where its joint's heatmap puts the joint (the
        # heatmap held fixed for the depth's gradient: the depths do not move the positions)
        depths = jnp.sum(self.depth(x) * jax.lax.stop_gradient(p[jnp.array(DEPTH_ROWS)]), axis=(1, 2))
        depth_scales = jax.nn.softplus(self.depth_scale(pooled)) + 0.01
        return ArmOutput(positions, scales, depths, depth_scales)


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
    return _expectation(jax.nn.softmax(logits.reshape(k, -1), axis=-1).reshape(k, h, w))


def _expectation(p) -> jnp.ndarray:
    """(K, h, w) probabilities -> (K, 2) expected (x, y) in cells."""
    k, h, w = p.shape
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
def predict(net: ArmNet, labels) -> ArmOutput:
    """One label map (120, 160) -> :class:`ArmOutput` (positions and scales px at that size)."""
    return net(labels)


@eqx.filter_jit
def predict_batch(net: ArmNet, labels) -> ArmOutput:
    """Label maps (N, 120, 160) -> :class:`ArmOutput` with a leading axis N."""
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


class ArmReading(NamedTuple):
    """:class:`ArmKeypoints`' reading of one observation: ``keypoints`` (K, 3) (x px, y
    px, confidence) at the observation's resolution; ``depths`` (4,) and
    ``depth_scales`` (4,) as :class:`ArmOutput` gives them (arm lengths)."""

    keypoints: np.ndarray
    depths: np.ndarray
    depth_scales: np.ndarray


class ArmKeypoints:
    """The shipped (or a given) network as a keypoint detector on observations: each
    joint's confidence is ``min(1, m / scale)``, with ``m`` the median scale of the
    network's held-out frames (a joint as certain as the typical one counts fully)."""

    def __init__(self, path=None):
        path = DEFAULT_FILE if path is None else path  # None: the shipped one
        self.net = load(path)
        self.median_scale_px = float(load_info(path)["median_scale_px"])

    def read(self, observation) -> ArmReading:
        """The network's keypoints and depths of ``observation`` (:class:`ArmReading`)."""
        out = predict(self.net, input_labels(observation.labels, observation.foreground))
        conf = np.minimum(1.0, self.median_scale_px / np.asarray(out.scales, np.float64))
        kp = np.concatenate([np.asarray(out.positions, np.float64), conf[:, None]], axis=1)
        h, w = observation.shape
        return ArmReading(scale_keypoints(kp, INPUT_SIZE, (w, h)), np.asarray(out.depths, np.float64),
                          np.asarray(out.depth_scales, np.float64))

    def __call__(self, observation) -> np.ndarray:
        """(K, 3) (x px, y px, confidence) at ``observation``'s resolution."""
        return self.read(observation).keypoints
