"""speed.precision=auto (speed=fast) and the warning for bf16 on a CPU that emulates it."""

from __future__ import annotations

import logging

import pytest
from omegaconf import OmegaConf

from motionnet_pl.builders import validate_job_config
from motionnet_pl.config.compose import compose_config
from motionnet_pl.training.precision import resolve_precision
from motionnet_pl.utils import hardware


def native(monkeypatch, value: bool) -> None:
    monkeypatch.setattr(hardware, "native_bf16", lambda device="cpu": value)
    monkeypatch.setattr(hardware, "cpu_name", lambda: "Test CPU 9000")


@pytest.mark.parametrize(("bf16", "want"), [(False, "32-true"), (True, "bf16-mixed")])
def test_speed_fast_resolves_auto_for_this_cpu(monkeypatch, bf16, want):
    native(monkeypatch, bf16)
    cfg = compose_config("train", "debug=smoke", "speed=fast", "trainer=cpu")
    validate_job_config(cfg)  # the schema takes auto
    assert cfg.speed.precision == "auto"
    assert resolve_precision(cfg) == want
    # The trainer reads it through its interpolation, and the recorded config says it.
    assert cfg.trainer.precision == want and cfg.speed.precision == want
    assert "auto" not in OmegaConf.to_yaml(cfg.speed)


def test_auto_given_to_the_trainer_itself_and_left_alone_elsewhere(monkeypatch):
    native(monkeypatch, False)
    cfg = OmegaConf.create(
        {"speed": {"precision": "32-true"}, "trainer": {"precision": "auto", "accelerator": "cpu"}}
    )
    assert resolve_precision(cfg) == "32-true" and cfg.trainer.precision == "32-true"
    cfg = OmegaConf.create({"trainer": {"precision": "16-mixed", "accelerator": "cpu"}})
    assert resolve_precision(cfg) == "16-mixed" and cfg.trainer.precision == "16-mixed"
    assert resolve_precision(OmegaConf.create({"seed": 1})) is None


def test_explicit_bf16_on_an_emulating_cpu_warns_in_one_line(monkeypatch, caplog):
    native(monkeypatch, False)
    cfg = compose_config("train", "debug=smoke", "speed=bf16", "trainer=cpu")
    with caplog.at_level(logging.WARNING, logger="motionnet_pl.training.precision"):
        assert resolve_precision(cfg) == "bf16-mixed"  # asked for by name: kept
    (record,) = caplog.records
    line = record.getMessage()
    assert "\n" not in line
    assert "trainer precision bf16-mixed" in line and "Test CPU 9000" in line
    assert "no AVX512-BF16 or AMX" in line and "speed.precision=auto (32-true here)" in line
    caplog.clear()
    native(monkeypatch, True)
    assert resolve_precision(cfg) == "bf16-mixed" and not caplog.records


def test_device_kind_of_lightning_accelerators(monkeypatch):
    assert hardware.device_kind("cpu") == "cpu"
    assert hardware.device_kind("gpu") == hardware.device_kind("cuda") == "cuda"
    monkeypatch.setattr(hardware.torch.cuda, "is_available", lambda: False)
    assert hardware.device_kind("auto") in ("cpu", "mps")
    monkeypatch.setattr(hardware.torch.cuda, "is_available", lambda: True)
    assert hardware.device_kind("auto") == "cuda" and hardware.device_kind(None) == "cuda"


def test_the_train_app_resolves_before_it_prints_and_fits(monkeypatch, capsys):
    from motionnet_pl import train as train_app

    native(monkeypatch, False)
    seen = {}
    monkeypatch.setattr(train_app, "build_loggers", lambda cfg, run_id=None: ([], None))
    monkeypatch.setattr(train_app, "apply_process_settings", lambda cfg: None)
    monkeypatch.setattr(
        train_app,
        "fit_and_test",
        lambda cfg, *a, **k: seen.setdefault("precision", cfg.trainer.precision) and {},
    )
    train_app._train(compose_config("train", "debug=smoke", "speed=fast", "trainer=cpu"))
    assert seen["precision"] == "32-true"
    printed = capsys.readouterr().out
    assert "precision: 32-true" in printed and "precision: auto" not in printed
