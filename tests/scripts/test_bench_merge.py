"""make bench: each script replaces its own marked region of BENCHMARKS.md."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "scripts"))

from bench_merge import merge_region  # noqa: E402


def test_regions_are_replaced_appended_and_notes_kept(tmp_path):
    f = tmp_path / "B.md"
    merge_region(f, "a", "# A one")
    assert f.read_text() == "<!-- begin: a -->\n# A one\n<!-- end: a -->\n"
    f.write_text(f.read_text() + "\nnotes by hand\n")
    merge_region(f, "b", "B one")
    merge_region(f, "a", "# A two\n")
    text = f.read_text()
    assert "# A one" not in text and text.startswith("<!-- begin: a -->\n# A two\n<!-- end: a -->")
    assert "notes by hand" in text and text.index("notes by hand") < text.index("B one")
    merge_region(f, "b", "B two")
    assert f.read_text().count("<!-- begin: b -->") == 1 and "B one" not in f.read_text()
    assert list(tmp_path.iterdir()) == [f]  # no temp file left


def test_unbalanced_markers_refused_and_file_untouched(tmp_path):
    f = tmp_path / "B.md"
    f.write_text("<!-- begin: a -->\nhalf\n")
    with pytest.raises(ValueError, match="unbalanced markers for region 'a'"):
        merge_region(f, "a", "x")
    assert f.read_text() == "<!-- begin: a -->\nhalf\n"
