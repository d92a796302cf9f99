"""TorchScript and ONNX export (motionnet_pl.deploy.export) give the eager outputs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from motionnet_pl.deploy.export import check_export, example_input, export, main, run_exported
from tests.helpers import random_bn_model as _random_bn_model


@pytest.mark.parametrize("fmt", ["torchscript", "onnx"])
def test_export_matches_eager(tmp_path, fmt):
    if fmt == "onnx":
        pytest.importorskip("onnxruntime")
    model = _random_bn_model()
    example = example_input(size=32, seed=1)
    path = tmp_path / f"m.{fmt}"
    diffs = export(model, path, fmt, example)
    assert path.is_file() and set(diffs) == {"disp", "cls", "state"}
    assert max(diffs.values()) <= 1e-4
    # Another input than the one traced with: the graph is general, not a constant. TorchScript
    # also takes another batch size; the ONNX graph has the example's shape.
    batch = 2 if fmt == "torchscript" else 1
    other = example_input(size=32, batch=batch, seed=7)
    disp, cls, state = run_exported(path, fmt, other)
    with torch.no_grad():
        want = model(other)
    assert disp.shape == (batch, 20, 2, 32, 32)
    np.testing.assert_allclose(disp, want.disp.numpy(), atol=1e-4, rtol=0)
    np.testing.assert_allclose(cls, want.cls.numpy(), atol=1e-4, rtol=0)


def test_check_export_detects_other_weights(tmp_path):
    model = _random_bn_model(seed=0)
    example = example_input(size=32, seed=1)
    path = tmp_path / "m.pt"
    export(model, path, "torchscript", example)
    with pytest.raises(RuntimeError, match="differs from eager"):
        check_export(path, "torchscript", _random_bn_model(seed=5), example)


def test_cli_random_init(tmp_path, capsys):
    out = tmp_path / "m.pt"
    argv = ["--random-init", "--format", "torchscript", "--out", str(out), "--grid", "32"]
    assert main(argv) == 0
    assert out.is_file()
    assert "max |exported - eager|" in capsys.readouterr().out
