"""Reading BVH motion capture files: the hierarchy, the channels, and the world
transforms of every joint per frame (NumPy).

A small parser of our own rather than a library: the format is a short grammar, the
reader must vectorise the forward kinematics over frames (the libraries build a Python
object per joint and frame), and the package should not depend on one that only tests
use (``bvhio`` reads our BVH output back in the tests).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

_AXES = {"X": 0, "Y": 1, "Z": 2}


@dataclasses.dataclass(frozen=True)
class BvhMotion:
    """A BVH file: joint ``names`` in file order with their ``parents`` (-1: root),
    rest ``offsets`` (J, 3) in the file's units, each joint's ``channels`` (names such
    as "Xposition", "Zrotation"), the ``motion`` (T, C) and the ``frame_time`` in s.
    End sites are not joints (they carry no channels)."""

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    motion: np.ndarray
    frame_time: float
    source: str = ""

    @property
    def n_frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    def index(self, name: str) -> int:
        return self.names.index(name)


def read_bvh(path_or_text) -> BvhMotion:
    """Parse a BVH file (a path, or the text itself when it starts with HIERARCHY)."""
    text = str(path_or_text)
    source = "<text>"
    if not text.lstrip().startswith("HIERARCHY"):
        p = Path(path_or_text)
        if not p.is_file():
            raise FileNotFoundError(f"no BVH file at {p}")
        text, source = p.read_text(encoding="utf-8", errors="replace"), str(p)
    tokens = text.split()
    pos = 0

    def take(what: str) -> str:
        nonlocal pos
        if pos >= len(tokens):
            raise ValueError(f"{source}: the file ends where {what} was expected (a truncated BVH?)")
        pos += 1
        return tokens[pos - 1]

    def number(what: str) -> float:
        t = take(what)
        try:
            return float(t)
        except ValueError:
            raise ValueError(f"{source}: expected a number for {what}, got {t!r}") from None

    if take("HIERARCHY") != "HIERARCHY":
        raise ValueError(f"{source} is not a BVH file (it does not start with HIERARCHY)")
    names, parents, offsets, channels = [], [], [], []
    stack: list[int] = []
    while True:
        t = take("a joint")
        if t in ("ROOT", "JOINT"):
            names.append(take("a joint name"))
            parents.append(stack[-1] if stack else -1)
            if take("{") != "{":
                raise ValueError(f"{source}: expected '{{' after joint {names[-1]}")
            if take("OFFSET") != "OFFSET":
                raise ValueError(f"{source}: expected OFFSET in joint {names[-1]}")
            offsets.append([number(f"the offset of {names[-1]}") for _ in range(3)])
            if take("CHANNELS") != "CHANNELS":
                raise ValueError(f"{source}: expected CHANNELS in joint {names[-1]}")
            n = int(number(f"the channel count of {names[-1]}"))
            ch = tuple(take(f"a channel of {names[-1]}") for _ in range(n))
            for c in ch:
                if len(c) != 9 or c[0] not in _AXES or c[1:] not in ("position", "rotation"):
                    raise ValueError(f"{source}: unknown channel {c!r} in joint {names[-1]}")
            channels.append(ch)
            stack.append(len(names) - 1)
        elif t == "End":
            take("Site")
            if take("{") != "{":
                raise ValueError(f"{source}: expected '{{' after End Site")
            while take("the end site's closing brace") != "}":
                pass
        elif t == "}":
            if not stack:
                raise ValueError(f"{source}: unbalanced braces in the hierarchy")
            stack.pop()
        elif t == "MOTION":
            break
        else:
            raise ValueError(f"{source}: unexpected {t!r} in the hierarchy")
    if stack or not names:
        raise ValueError(f"{source}: the hierarchy is empty or not closed before MOTION")
    if take("Frames:") != "Frames:":
        raise ValueError(f"{source}: expected 'Frames:' after MOTION")
    n_frames = int(number("the frame count"))
    if (take("Frame"), take("Time:")) != ("Frame", "Time:"):
        raise ValueError(f"{source}: expected 'Frame Time:'")
    frame_time = number("the frame time")
    n_ch = sum(len(c) for c in channels)
    values = np.array(tokens[pos:pos + n_frames * n_ch], dtype=np.float64) if n_frames else np.zeros(0)
    if values.size < n_frames * n_ch:
        got = values.size // max(n_ch, 1)
        raise ValueError(f"{source}: {n_frames} frames declared but only {got} complete frames of {n_ch} channels "
                         "in the file (a truncated BVH?)")
    if not (frame_time > 0 and np.isfinite(frame_time)):
        raise ValueError(f"{source}: the frame time must be positive, got {frame_time}")
    if not np.isfinite(values).all():
        raise ValueError(f"{source}: the motion holds NaN or inf values")
    return BvhMotion(tuple(names), tuple(parents), np.asarray(offsets, np.float64), tuple(channels),
                     values.reshape(n_frames, n_ch), float(frame_time), source)


def _axis_rotations(angles_rad: np.ndarray, axis: int) -> np.ndarray:
    c, s = np.cos(angles_rad), np.sin(angles_rad)
    R = np.zeros(angles_rad.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[..., axis, axis] = 1.0
    R[..., i, i], R[..., i, j], R[..., j, i], R[..., j, j] = c, -s, s, c
    return R


def world_transforms(m: BvhMotion) -> tuple[np.ndarray, np.ndarray]:
    """(R_world_joint (T, J, 3, 3), p_world (T, J, 3)) in the file's units: each joint's
    local transform is its offset (or its position channels) and the product of its
    rotation channels in the order listed (BVH's convention), composed from the root."""
    T, J = m.n_frames, len(m.names)
    R = np.zeros((T, J, 3, 3))
    p = np.zeros((T, J, 3))
    col = 0
    for j, (parent, ch) in enumerate(zip(m.parents, m.channels)):
        local_t = np.broadcast_to(m.offsets[j], (T, 3)).copy()
        local_R = np.broadcast_to(np.eye(3), (T, 3, 3)).copy()
        for c in ch:
            v = m.motion[:, col]
            col += 1
            if c.endswith("position"):
                local_t[:, _AXES[c[0]]] = v
            else:
                local_R = local_R @ _axis_rotations(np.radians(v), _AXES[c[0]])
        if parent < 0:
            R[:, j], p[:, j] = local_R, local_t
        else:
            R[:, j] = R[:, parent] @ local_R
            p[:, j] = p[:, parent] + np.einsum("tij,tj->ti", R[:, parent], local_t)
    return R, p
