"""The README's stable public names exist as it writes them."""

import re
from pathlib import Path

import jaxmocap as jm

README = Path(__file__).resolve().parents[1] / "README.md"


def test_every_name_of_the_stable_names_table_exists():
    text = README.read_text()
    table = text.split("## Stable public names", 1)[1].split("\n\n", 2)[1]
    names = set()
    for row in table.splitlines()[2:]:
        first = row.split("|")[1]
        for code in re.findall(r"`([^`]+)`", first):
            head = re.match(r"(jaxmocap\.)?([A-Za-z_][\w.]*)", code.strip())
            if head:
                names.add(head.group(2))
    assert {"Camera", "JOINT_NAMES", "track", "load_sequence", "ParticleFilterConfig"} <= names, names
    missing = []
    for name in sorted(names):
        obj = jm
        for part in name.split("."):
            if not hasattr(obj, part):
                missing.append(name)
                break
            obj = getattr(obj, part)
    assert not missing, f"named in README's stable names but not in jaxmocap: {missing}"
