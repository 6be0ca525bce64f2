"""The motion-capture data the experiments may use: the Bandai Namco Research Motion
dataset (https://github.com/BandaiNamcoResearchInc/Bandai-Namco-Research-Motiondataset,
CC BY-NC 4.0), its allowed contents, and the contents reserved for an independent
evaluation, which every script here refuses to open, render, fit or tune on.

A mirror is either a checkout of the repository or a git directory of it (as a
``git clone --mirror`` or a fetched snapshot leaves it): files are listed and read with
``git`` then, without a work tree.
"""

from __future__ import annotations

import fnmatch
import re
import subprocess
from pathlib import Path

#: the contents the development set and the priors may use, per dataset
ALLOWED_CONTENTS: dict[int, tuple[str, ...]] = {
    1: ("bow", "dance-long", "dance-short", "punch", "slash", "kick", "respond", "dash", "run", "walk", "walk-back",
        "walk-left", "walk-right"),
    2: ("run", "walk", "walk-turn-left", "walk-turn-right"),
}
#: kept for an independent evaluation: never opened, rendered, fitted or tuned on
RESERVED_CONTENTS: tuple[str, ...] = ("guide", "bye", "byebye", "call", "raise-up-*", "wave-*")

_NAME = re.compile(r"dataset-(?P<dataset>[12])_(?P<content>[a-z-]+)_(?P<style>[a-z-]+)_(?P<take>\d+)\.bvh$")
_DATA_DIR = "dataset/Bandai-Namco-Research-Motiondataset-{}/data"


class ReservedContentError(ValueError):
    """A file of a reserved content was asked for."""


def parse_name(path) -> dict:
    """{dataset, content, style, take} of a dataset file name; ValueError if it is not one."""
    m = _NAME.search(Path(str(path)).name)
    if not m:
        raise ValueError(f"{path} is not a file of the Bandai Namco motion dataset (dataset-N_content_style_NNN.bvh)")
    d = m.groupdict()
    return dict(dataset=int(d["dataset"]), content=d["content"], style=d["style"], take=int(d["take"]))


def is_reserved(content: str) -> bool:
    return any(fnmatch.fnmatchcase(content, pattern) for pattern in RESERVED_CONTENTS)


def check_allowed(path) -> dict:
    """The parsed name of an allowed file; ReservedContentError for a reserved content,
    ValueError for any other content that is not allowed."""
    info = parse_name(path)
    if is_reserved(info["content"]):
        raise ReservedContentError(f"{Path(str(path)).name}: the content {info['content']!r} is reserved for an "
                                   "independent evaluation; the experiments never open, render, fit or tune on it")
    if info["content"] not in ALLOWED_CONTENTS[info["dataset"]]:
        raise ValueError(f"{Path(str(path)).name}: the content {info['content']!r} of dataset {info['dataset']} is not "
                         f"among the allowed ones ({', '.join(ALLOWED_CONTENTS[info['dataset']])})")
    return info


class Mirror:
    """The dataset's files in a checkout or a git directory."""

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.exists():
            raise FileNotFoundError(f"--mirror {self.path} does not exist; point it at a clone of "
                                    "BandaiNamcoResearchInc/Bandai-Namco-Research-Motiondataset")
        self.git = (self.path / "HEAD").is_file() and (self.path / "objects").is_dir()

    def _git(self, *args) -> str:
        return subprocess.run(["git", "--git-dir", str(self.path), *args], check=True, capture_output=True,
                              text=True).stdout

    def allowed_files(self) -> list[str]:
        """The allowed contents' BVH files (paths inside the repository), sorted; the
        reserved ones are never listed."""
        out = []
        for ds in (1, 2):
            folder = _DATA_DIR.format(ds)
            if self.git:
                names = self._git("ls-tree", "--name-only", "HEAD", folder + "/").split()
            else:
                names = [f"{folder}/{p.name}" for p in (self.path / folder).glob("*.bvh")]
            for n in names:
                if not n.endswith(".bvh"):
                    continue
                try:
                    info = parse_name(n)
                except ValueError:
                    continue
                if not is_reserved(info["content"]) and info["content"] in ALLOWED_CONTENTS[info["dataset"]]:
                    out.append(n)
        if not out:
            raise FileNotFoundError(f"no dataset BVH files under {self.path} (expected {_DATA_DIR.format(1)}/...)")
        return sorted(out)

    def read_text(self, name: str) -> str:
        """One allowed file's text (a reserved one is refused before it is read)."""
        check_allowed(name)
        if self.git:
            try:
                return self._git("show", f"HEAD:{name}")
            except subprocess.CalledProcessError:
                raise FileNotFoundError(f"{name} is listed but its content is not in the mirror {self.path} (a partial "
                                        "snapshot without its largest files?)") from None
        return (self.path / name).read_text(encoding="utf-8")


CREDIT = ("Motion capture: Bandai Namco Research Motion dataset (Bandai Namco Research Inc.), CC BY-NC 4.0, "
          "https://github.com/BandaiNamcoResearchInc/Bandai-Namco-Research-Motiondataset")
