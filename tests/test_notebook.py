"""The walk-through notebook runs top to bottom (nbclient) on the smoke data of the sweep test."""

from __future__ import annotations

import csv
import json
import sys

import nbformat
import pytest

NOTEBOOKS = __import__("pathlib").Path(__file__).resolve().parents[1] / "notebooks"


def test_the_committed_notebook_is_what_the_generator_writes(tmp_path):
    sys.path.insert(0, str(NOTEBOOKS))
    try:
        import make_walkthrough
    finally:
        sys.path.remove(str(NOTEBOOKS))
    built = make_walkthrough.build()
    committed = nbformat.read(NOTEBOOKS / "walkthrough.ipynb", as_version=4)
    nbformat.validate(committed)
    assert [c.source for c in committed.cells] == [c.source for c in built.cells]


@pytest.fixture
def venv_kernel(tmp_path, monkeypatch) -> str:
    """A kernelspec running this interpreter (the venv's ipykernel), found via JUPYTER_PATH."""
    spec = tmp_path / "jupyter" / "kernels" / "motionnet-test"
    spec.mkdir(parents=True)
    argv = [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"]
    (spec / "kernel.json").write_text(
        json.dumps({"argv": argv, "display_name": "motionnet", "language": "python"})
    )
    monkeypatch.setenv("JUPYTER_PATH", str(tmp_path / "jupyter"))
    return "motionnet-test"


@pytest.mark.slow  # a kernel that trains and reads the sweep
def test_the_walkthrough_runs_top_to_bottom(sweep, venv_kernel, tmp_path, monkeypatch):  # noqa: F811
    from nbclient import NotebookClient

    home = sweep[0]
    monkeypatch.setenv("MOTIONNET_HOME", str(home))
    monkeypatch.setenv("MOTIONNET_TRAIN_STEPS", "2")
    nb = nbformat.read(NOTEBOOKS / "walkthrough.ipynb", as_version=4)
    NotebookClient(
        nb, timeout=300, kernel_name=venv_kernel, resources={"metadata": {"path": str(tmp_path)}}
    ).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.output_type == "error"]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 3  # input frames, prediction figure, report chart
    text = "".join(o.get("data", {}).get("text/markdown", "") for o in outputs)
    assert "| seed=1 |" in text and "| seed=2 |" in text
    assert (home / "walkthrough_report" / "report.md").is_file()
    # The Python API on a run's logged model, and the report's networks by the one loader.
    printed = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert "(1, 64, 64) (1, 20, 2, 64, 64)" in printed and "moving cells:" in printed
    with (home / "walkthrough_report" / "report.csv").open() as fh:
        backbones = [r["backbone"] for r in csv.DictReader(fh) if r["source"] == "ours"]
    assert backbones == ["STPN", "STPN"]
