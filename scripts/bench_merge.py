"""Replace one generated region of a Markdown file, keeping everything else (notes by hand).

A region is delimited by ``<!-- begin: NAME -->`` and ``<!-- end: NAME -->`` lines; a file
without that region gets it appended. The file is written atomically (temp file + rename).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def merge_region(path: str | Path, name: str, text: str) -> Path:
    """Put ``text`` between the ``name`` markers of ``path`` (created when missing)."""
    path = Path(path)
    begin, end = f"<!-- begin: {name} -->", f"<!-- end: {name} -->"
    block = f"{begin}\n{text.strip()}\n{end}\n"
    old = path.read_text() if path.is_file() else ""
    i, j = old.find(begin), old.find(end)
    if i >= 0 and j > i:
        new = old[:i] + block + old[j + len(end) :].lstrip("\n")
    elif i >= 0 or j >= 0:
        raise ValueError(f"{path}: unbalanced markers for region {name!r} ({begin} / {end})")
    else:
        new = (old.rstrip("\n") + "\n\n" if old else "") + block
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w") as f:
        f.write(new)
    os.replace(tmp, path)
    return path
