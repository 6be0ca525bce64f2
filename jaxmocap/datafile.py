"""``.npz`` data files with a JSON header: the arrays and a ``meta_json`` entry whose
``format`` names the file's kind (the shipped pose prior and depth lifter)."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np


def read_npz_with_meta(path, *, required: set[str], file_format: str, what: str, remedy: str) -> tuple[dict, dict]:
    """(arrays, meta) of the file at ``path`` (a path or an importlib resource).  Raises
    FileNotFoundError saying ``remedy`` when it is missing, ValueError when it is not a
    readable ``.npz`` (truncated, another kind of file), when an array of ``required``
    or ``meta_json`` is missing or when its format is not ``file_format``; ``what``
    names the kind of file in the messages."""
    p = path if hasattr(path, "open") else Path(path)
    try:
        with p.open("rb") as f, np.load(f, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise FileNotFoundError(f"no {what} at {path}; {remedy}") from None
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as e:
        raise ValueError(f"{path} is not a readable {what} file ({e}); it may be truncated: {remedy}") from None
    missing = (set(required) | {"meta_json"}) - set(arrays)
    if missing:
        raise ValueError(f"{path} is not a {what} file (no {', '.join(sorted(missing))})")
    meta = json.loads(str(arrays.pop("meta_json")))
    if meta.get("format") != file_format:
        raise ValueError(f"{path}: unknown {what} format {meta.get('format')!r} (expected {file_format!r})")
    return arrays, meta
