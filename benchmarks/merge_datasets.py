"""Merge dataset folders into one (copies of the trials' files or bag folders, and of a ``profile.toml``; file
names prefixed by their folder's name), e.g. the zoo and
the zoo-intact preset of another seed, for the cause experiment of docs/generalisation.md:

    python benchmarks/merge_datasets.py OUT data/zoo data/zoo-intact-s1
"""

from __future__ import annotations

import csv
import shutil
import sys
from pathlib import Path


def merge(out: Path, sources: list[Path]) -> Path:
    """Dataset folders into one: trial files or bag folders copied under ``<source>_<name>``, the manifests
    joined (columns united), a ``profile.toml`` of the first source that has one copied."""
    out.mkdir(parents=True, exist_ok=True)
    rows, header = [], []
    for src in sources:
        with open(src / "manifest.csv", newline="") as f:
            reader = csv.DictReader(f)
            header += [c for c in reader.fieldnames or () if c not in header]
            for row in reader:
                rel = Path(row["file"])
                dst = rel.parent / f"{src.name}_{rel.name}"
                (out / dst.parent).mkdir(parents=True, exist_ok=True)
                if (src / rel).is_dir():
                    shutil.copytree(src / rel, out / dst, dirs_exist_ok=True)
                else:
                    shutil.copyfile(src / rel, out / dst)
                rows.append({**row, "file": dst.as_posix(), "trial": str(len(rows))})
        for extra in ("profile.toml",):
            if (src / extra).is_file() and not (out / extra).exists():
                shutil.copyfile(src / extra, out / extra)
    with open(out / "manifest.csv", "w", newline="") as f:
        w = csv.DictWriter(f, header, restval="")
        w.writeheader()
        w.writerows(rows)
    return out

if __name__ == "__main__":
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    print(merge(Path(sys.argv[1]), [Path(p) for p in sys.argv[2:]]))
