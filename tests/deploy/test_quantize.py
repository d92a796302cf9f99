"""int8 post-training quantization (motionnet_pl.deploy.quantize) and its route through
``compile_for_inference(precision="int8")`` and the test loop (``speed.inference``)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from motionnet_pl.deploy import quantize
from motionnet_pl.deploy.fast import compile_for_inference
from motionnet_pl.models.output import MotionNetOutput
from motionnet_pl.models.postprocess import suppress_jitter
from motionnet_pl.utils import hardware
from tests.helpers import random_bev, random_bn_model

int8_here = pytest.mark.skipif(
    not quantize.int8_cpu_features(), reason="this CPU has no VNNI / AMX int8"
)


@pytest.mark.slow
@int8_here
@pytest.mark.parametrize("backend", ["openvino", "pt2e"])
def test_int8_outputs_close_to_eager_and_batch_free(backend):
    model = random_bn_model()
    calibration = [random_bev(batch=1, size=16, seed=s) for s in range(2, 6)]
    fast = compile_for_inference(
        model,
        precision="int8",
        compile=backend == "pt2e",
        calibration=calibration,
        input_shape=(5, 13, 16, 16),
        int8_backend=backend,
    )
    bev = random_bev(batch=3, size=16, seed=1)  # another batch size than calibrated with
    with torch.no_grad():
        want = model(bev)
    got = fast(bev)
    # (OpenVINO's graph gives the absolute motion, relative=False: compare that)
    outputs = {"disp": MotionNetOutput.absolute_disp, "cls": None, "state": None}
    for name, absolute in outputs.items():
        w, g = (absolute(o) if absolute else getattr(o, name) for o in (want, got))
        assert g.dtype == torch.float32 and g.shape == w.shape
        # One int8 step per layer: a few per cent of each output's range at most.
        assert (g - w).abs().max().item() <= 0.03 * w.abs().max().item(), name
    agree = (got.cls.argmax(1) == want.cls.argmax(1)).float().mean().item()
    assert agree >= 0.99
    # Jitter suppression and argmax in the same int8 graph: the int8 outputs, post-processed.
    disp, cls, state = fast.postprocessed()(bev)
    expect = suppress_jitter(got.absolute_disp(), got.cls, got.state)
    assert (cls == got.cls.argmax(1)).float().mean().item() >= 0.99
    assert (state == got.state.argmax(1)).float().mean().item() >= 0.99
    close = ((disp - expect).abs() <= 0.03 * expect.abs().max()).float().mean().item()
    assert close >= 0.99
    assert model.training is False and any(  # the caller's model is left as it was
        isinstance(m, torch.nn.BatchNorm2d) for m in model.modules()
    )


@int8_here
def test_openvino_int8_takes_occupancy_and_postprocesses_by_the_jitter_rules():
    pytest.importorskip("openvino")
    model = random_bn_model()
    calibration = [random_bev(batch=1, size=16, seed=s) for s in (2, 3)]
    fast = compile_for_inference(model, precision="int8", calibration=calibration)
    bev = random_bev(batch=2, size=16, seed=1)
    occupancy = bev.to(torch.uint8)  # the voxeliser's: the graph's uint8 entry
    out, same = fast(occupancy), fast(bev)
    assert out.relative is False and out.disp.shape == (2, 20, 2, 16, 16)
    # The 0 / 1 occupancy is exact in uint8: the same quantized graph, the same values.
    for name in ("disp", "cls", "state"):
        torch.testing.assert_close(getattr(out, name), getattr(same, name), atol=1e-6, rtol=0)
    # Jitter suppression and argmax in numpy after OpenVINO: the same cells as the torch rules
    # on the same outputs (a threshold that zeroes some cells and keeps others).
    norm = out.disp[:, -1].norm(dim=1)
    by_norm = {"use_class": False, "use_state": False, "min_norm": float(norm.median())}
    for rules in (by_norm, {}, {"use_class": False}):
        disp, cls, state = fast.postprocessed(**rules)(occupancy)
        want = suppress_jitter(out.disp, out.cls, out.state, **rules)
        torch.testing.assert_close(disp, want, atol=0, rtol=0)
        assert torch.equal(cls, out.cls.argmax(1)) and torch.equal(state, out.state.argmax(1))
        if rules is by_norm:
            assert 0 < int((want[:, -1, 0] != 0).sum()) < norm.numel()


def test_int8_refuses_a_gpu_a_cpu_without_vnni_and_no_calibration(monkeypatch):
    model = random_bn_model()
    with pytest.raises(quantize.Int8Error, match="CPU path.*precision=auto"):
        compile_for_inference(model, precision="int8", device="meta", calibration=[])
    with pytest.raises(quantize.Int8Error, match="backend 'tensorrt': expected one of"):
        compile_for_inference(model, precision="int8", int8_backend="tensorrt")
    monkeypatch.setattr(quantize, "int8_cpu_features", lambda: [])
    monkeypatch.setattr(hardware, "native_bf16", lambda device="cpu": False)
    with pytest.raises(quantize.Int8Error, match=r"AVX512-VNNI.*none.*precision=auto \(fp32 here"):
        compile_for_inference(model, precision="int8")
    monkeypatch.setattr(hardware, "native_bf16", lambda device="cpu": True)
    with pytest.raises(quantize.Int8Error, match=r"precision=auto \(bf16 here"):
        compile_for_inference(model, precision="int8")


def test_calibration_refuses_missing_empty_and_other_grid_by_name():
    with pytest.raises(quantize.Int8Error, match="needs calibration data"):
        quantize.calibration_inputs(None, (5, 13, 16, 16))
    with pytest.raises(quantize.Int8Error, match="holds no clip"):
        quantize.calibration_inputs([], (5, 13, 16, 16))
    clips = [{"bev": random_bev(size=16), "clip_id": ["s1_c0"]},
             {"bev": random_bev(size=32), "clip_id": ["scene-7_c3"]}]  # fmt: skip
    with pytest.raises(quantize.Int8Error, match=r"clip scene-7_c3: 5 frames of 13 x 32 x 32"):
        quantize.calibration_inputs(clips, (5, 13, 16, 16))
    got = quantize.calibration_inputs([random_bev(size=16)[0]] * 5, (5, 13, 16, 16), limit=3)
    assert [t.shape for t in got] == [torch.Size([1, 5, 13, 16, 16])] * 3  # [T,Z,H,W] batched


@int8_here
@pytest.mark.xdist_group("smoke_home")
def test_int8_test_loop_metrics_within_one_percent_of_fp32(home, monkeypatch):
    """The smoke model on its test split through the Lightning test loop: int8 (calibrated on
    the train split, ``speed.inference``) against the training forward, every metric."""
    import lightning as L
    from hydra.utils import instantiate
    from omegaconf import OmegaConf, open_dict

    from motionnet_pl.builders import build_module
    from motionnet_pl.checkpoints.loader import load_weights
    from motionnet_pl.config.compose import compose_config

    monkeypatch.setenv("MOTIONNET_HOME", str(home))
    ckpt = sorted(home.glob("runs/train/*/checkpoints/last.ckpt"))[0]
    cfg = compose_config("eval", "experiment=smoke", f"ckpt_path={ckpt}")
    results, modules = {}, {}
    for name, inference in (
        ("fp32", None),
        ("int8", {"precision": "int8", "calibration_clips": 4}),
    ):
        with open_dict(cfg):
            cfg.speed.inference = OmegaConf.create(inference) if inference else None
        module = build_module(cfg)
        load_weights(module, ckpt)
        trainer = L.Trainer(accelerator="cpu", devices=1, logger=False, enable_checkpointing=False,
                            enable_progress_bar=False, enable_model_summary=False)  # fmt: skip
        datamodule = instantiate(cfg.data)
        trainer.test(module, datamodule=datamodule, verbose=False)
        results[name] = dict(module.test_results)
        modules[name] = module
    compared = 0
    for key, value in results["fp32"].items():
        if key == "s_per_clip" or not math.isfinite(value) or value == 0:
            continue
        compared += 1
        assert abs(results["int8"][key] - value) <= 0.01 * abs(value), (key, value)
    assert compared >= 10
    # The per-cell class argmax on the non-empty cells of every test clip.
    int8 = modules["int8"].__dict__["_fast_predictor"]
    fp32 = modules["fp32"].net.eval()  # the test loop hands the module back in train mode
    same = cells = 0
    with torch.no_grad():
        for batch in datamodule.test_dataloader():
            want = fp32(batch["bev"]).cls.argmax(1)
            got = int8(batch["bev"]).cls.argmax(1)
            mask = batch["non_empty"].bool()
            same += int((want == got)[mask].sum())
            cells += int(mask.sum())
    assert cells > 0 and same >= 0.99 * cells, (same, cells)


def test_predict_cli_int8_without_a_calibration_cache_is_one_line(mini_nuscenes, tmp_path):
    from motionnet_pl.deploy import predict

    argv = ["--root", str(mini_nuscenes.root), "--random-init", "--out", str(tmp_path / "p"),
            "--half-extent", "4", "--precision", "int8"]  # fmt: skip
    with pytest.raises(quantize.Int8Error, match="--calibration-cache DIR"):
        predict.calibration_settings(None, None)
    assert predict.main(argv) == 2
    assert not (tmp_path / "p").exists()  # refused before anything is written


@pytest.mark.slow
@int8_here
@pytest.mark.xdist_group("smoke_home")
def test_predict_cli_int8_streams_a_scene_calibrated_on_the_cache(home, smoke_data, tmp_path):
    from motionnet_pl.deploy import predict

    ckpt = sorted(home.glob("runs/train/*/checkpoints/last.ckpt"))[0]
    world = next(p for p in smoke_data.rglob("v1.0-*") if p.is_dir()).parent
    cache = next(p.parent for p in smoke_data.rglob("manifest.json"))
    out = tmp_path / "p"
    argv = ["--root", str(world), "--ckpt", str(ckpt), "--out", str(out), "--max-sweeps", "4",
            "--precision", "int8", "--calibration-cache", str(cache), "--no-video"]  # fmt: skip
    assert predict.main(argv) == 0
    with np.load(out / "predictions.npz", allow_pickle=False) as z:
        assert z["cls"].shape[0] == 4
