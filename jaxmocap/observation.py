"""The observation of one frame that the costs consume: the three-class segmented image
and the distance map to the nearest image edge (thesis 2.4.4.1, 3.5.1)."""

from __future__ import annotations

import cv2
import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .body import BACKGROUND


class Observation(eqx.Module):
    """``labels`` (H, W) int32 in {0 background, 1 head, 2 arms, 3 clothes};
    ``edge_distance_px`` (H, W) float32, each pixel's distance to the nearest image
    edge (pixels); ``foreground`` (H, W) bool, the silhouette; ``keypoints`` None, or
    (K, 3) float32 (x px, y px, confidence) of a 2-D detector's
    :data:`jaxmocap.keypoints.KEYPOINT_JOINTS` at this resolution (:meth:`with_keypoints`;
    the trackers then add :mod:`jaxmocap.keypoints`' term to their costs)."""

    labels: jnp.ndarray
    edge_distance_px: jnp.ndarray
    foreground: jnp.ndarray
    keypoints: jnp.ndarray | None = None

    def with_keypoints(self, keypoints) -> "Observation":
        """This observation with a detector's keypoints (K, 3) at its resolution."""
        from .keypoints import check_keypoints

        return Observation(self.labels, self.edge_distance_px, self.foreground,
                           jnp.asarray(check_keypoints(keypoints)[0]))

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.labels.shape)


def edge_distance_map(edges: np.ndarray) -> np.ndarray:
    """Euclidean distance (px, float32) of every pixel to the nearest nonzero edge pixel.
    An image without edges gets a constant large distance (its diagonal)."""
    edges = np.asarray(edges) > 0
    if not edges.any():
        return np.full(edges.shape, float(np.hypot(*edges.shape)), np.float32)
    return cv2.distanceTransform((~edges).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE).astype(np.float32)


def class_boundaries(class_map: np.ndarray) -> np.ndarray:
    """Pixels where the class changes to a 4-neighbour (edges of an ideal segmentation)."""
    c = np.asarray(class_map)
    e = np.zeros(c.shape, bool)
    e[:, 1:] |= c[:, 1:] != c[:, :-1]
    e[1:, :] |= c[1:, :] != c[:-1, :]
    return e


def observation_from_class_map(class_map: np.ndarray, edges: np.ndarray | None = None) -> Observation:
    """An ideal observation from a true class map (synthetic sequences, tests).

    Edges default to the class boundaries (occluding contours and class changes)."""
    c = np.asarray(class_map).astype(np.int32)
    if edges is None:
        edges = class_boundaries(c)
    return Observation(
        labels=jnp.asarray(c),
        edge_distance_px=jnp.asarray(edge_distance_map(edges)),
        foreground=jnp.asarray(c != BACKGROUND),
    )
