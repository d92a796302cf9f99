"""The LightningModule sums the terms it is given and evaluates with the metrics."""

from __future__ import annotations

import functools

import pytest
import torch

from motionnet_pl.losses.base import LossTerm
from motionnet_pl.losses.terms import ClassificationLoss, MotionLoss, StateLoss
from motionnet_pl.models.backbones.stpn import STPN
from motionnet_pl.models.heads import MotionNetHeads
from motionnet_pl.models.motionnet import MotionNet
from motionnet_pl.training.module import MotionNetModule
from tests.helpers import random_bev, tiny_batch


class ConstantTerm(LossTerm):
    """A user-defined term: a constant, to check the module's weighted sum."""

    def __init__(self, value: float, weight: float = 1.0, name: str = "const"):
        super().__init__(name=name, weight=weight)
        self.value = value

    def __call__(self, outputs, batch):
        return outputs.disp.sum() * 0.0 + self.value


def make_module(terms, **kwargs) -> MotionNetModule:
    """MotionNet with ``terms``; ``kwargs`` go to ``MotionNetModule`` (speed switches)."""
    net = MotionNet(STPN(in_channels=13, num_frames=5), MotionNetHeads(in_channels=32))
    return MotionNetModule(
        net=net,
        losses=terms,
        optimizer=functools.partial(torch.optim.Adam, lr=1e-3),
        metrics={"border": 2},
        **kwargs,
    )


def test_total_is_the_weighted_sum_of_the_terms():
    module = make_module({"a": ConstantTerm(2.0, 0.5, "a"), "b": ConstantTerm(3.0, 2.0, "b")})
    batch = tiny_batch()
    total, values = module.compute_losses(module(batch["bev"]), batch)
    assert values["a"].item() == pytest.approx(2.0)
    assert values["b"].item() == pytest.approx(3.0)
    assert total.item() == pytest.approx(0.5 * 2.0 + 2.0 * 3.0)


def test_pair_terms_are_left_out_of_single_clip_evaluation():
    class PairTerm(ConstantTerm):
        needs_pair = True

    module = make_module([ConstantTerm(1.0, 1.0, "a"), PairTerm(5.0, 1.0, "p")])
    batch = tiny_batch()
    total, values = module.compute_losses(module(batch["bev"]), batch, single_clip=True)
    assert set(values) == {"a"} and total.item() == pytest.approx(1.0)
    assert module.needs_pair


def test_duplicate_or_missing_terms_are_refused():
    with pytest.raises(ValueError, match="unique"):
        make_module([ConstantTerm(1.0, name="x"), ConstantTerm(2.0, name="x")])
    with pytest.raises(ValueError, match="no loss terms"):
        make_module([])


def test_training_steps_reduce_the_base_loss():
    torch.manual_seed(0)
    module = make_module([ClassificationLoss(), StateLoss(), MotionLoss()])
    batch = tiny_batch()
    opt = torch.optim.Adam(module.parameters(), lr=2e-3)
    module.train()
    losses = []
    for _ in range(8):
        opt.zero_grad()
        total, _ = module.compute_losses(module(batch["bev"]), batch)
        total.backward()
        opt.step()
        losses.append(total.item())
    assert losses[-1] < 0.7 * losses[0]


def _module_pair(**speed) -> tuple[MotionNetModule, MotionNetModule]:
    """Two modules with the same weights: plain, and with the given speed switches."""
    torch.manual_seed(0)
    plain = make_module([ClassificationLoss(), StateLoss(), MotionLoss()])
    fast = make_module([ClassificationLoss(), StateLoss(), MotionLoss()], **speed)
    fast.net.load_state_dict(plain.net.state_dict())
    return plain, fast


def _loss_and_grads(module: MotionNetModule, batch: dict):
    module.train()
    module.zero_grad()
    total, _ = module.compute_losses(module(batch["bev"]), batch)
    total.backward()
    return total.detach(), {n: p.grad.clone() for n, p in module.named_parameters()}


def test_channels_last_module_trains_like_the_plain_one():
    plain, fast = _module_pair(channels_last=True)
    conv = fast.net.backbone.stem[0].conv.weight
    assert conv.is_contiguous(memory_format=torch.channels_last) and not conv.is_contiguous()
    assert set(fast.state_dict()) == set(plain.state_dict())
    # float64: at a 16 x 16 grid the deepest BatchNorm sees 2 values per channel, so fp32
    # rounding differences of the two layouts grow to a percent in the first layers' gradients.
    plain, fast = plain.double(), fast.double()
    assert fast.net.backbone.stem[0].conv.weight.is_contiguous(memory_format=torch.channels_last)
    batch = {k: v.double() if torch.is_tensor(v) and v.is_floating_point() else v
             for k, v in tiny_batch().items()}  # fmt: skip
    out = fast(batch["bev"])  # handed to the loss terms in contiguous memory again
    assert out.disp.is_contiguous() and out.cls.is_contiguous() and out.state.is_contiguous()
    (l1, g1), (l2, g2) = _loss_and_grads(plain, batch), _loss_and_grads(fast, batch)
    torch.testing.assert_close(l2, l1, atol=1e-10, rtol=1e-10)
    for name in g1:
        torch.testing.assert_close(g2[name], g1[name], atol=1e-9, rtol=1e-8, msg=name)


def test_speed_config_group_reaches_the_module():
    from motionnet_pl.builders import build_module
    from motionnet_pl.config.schema import validate_config
    from motionnet_pl.errors import ConfigError
    from tests.helpers import compose_train

    cfg = compose_train("speed=fast", "trainer=cpu")
    assert cfg.trainer.precision == "auto"  # resolved by the apps (tests/training/test_precision)
    assert cfg.speed.channels_last and cfg.speed.compile is True
    module = build_module(compose_train("speed.channels_last=true", "trainer=cpu"))
    assert module.channels_last and module.__dict__["_compiled_net"] is None
    module = build_module(compose_train("+speed.compile={mode: default}", "trainer=cpu"))
    assert module.__dict__["_compiled_net"] is not None
    assert all(not k.startswith("_compiled") for k in module.state_dict())
    with pytest.raises(ConfigError, match="speed.channels_last"):
        validate_config(compose_train("speed.channels_last=3"))
    module = build_module(compose_train("speed.inference={precision: bf16}", "trainer=cpu"))
    assert module.inference_cfg == {"precision": "bf16"}
    with pytest.raises(ConfigError, match="speed.inference.precision"):
        validate_config(compose_train("speed.inference={precision: fp16}"))
    with pytest.raises(ConfigError, match="speed.inference.fast"):
        validate_config(compose_train("speed.inference={fast: true}"))
    assert build_module(compose_train("speed=fast", "trainer=cpu")).fused_optimizer


def test_fused_optimizer_steps_like_the_loop_one():
    """``speed.fused_optimizer``: Adam's fused kernel, the same update as its per-parameter
    loop (one step on the same batch from the same weights: the same gradients)."""
    batch = tiny_batch()
    torch.manual_seed(0)
    plain = make_module([ClassificationLoss(), StateLoss(), MotionLoss()])
    fused = make_module([ClassificationLoss(), StateLoss(), MotionLoss()], fused_optimizer=True)
    fused.load_state_dict(plain.state_dict())
    start = [p.detach().clone() for p in plain.parameters()]
    opts = [m.configure_optimizers() for m in (plain, fused)]
    assert [o.param_groups[0]["fused"] for o in opts] == [None, True]
    for module, opt in zip((plain, fused), opts, strict=True):
        opt.zero_grad()
        module.compute_losses(module(batch["bev"]), batch)[0].backward()
        opt.step()
    for a, b in zip(plain.parameters(), fused.parameters(), strict=True):
        torch.testing.assert_close(b, a, atol=1e-7, rtol=1e-6)
    moved = sum(int((a != s).any()) for a, s in zip(plain.parameters(), start, strict=True))
    assert moved >= len(start) // 2  # the step did update the weights


@pytest.mark.slow
def test_compiled_bf16_channels_last_step_matches_eager():
    """The fast training path (speed=fast): compiled forward and backward, channels-last.

    In fp32 it gives the eager loss and gradients of the same weights; under bf16 autocast its
    loss is the eager bf16 loss within bf16 rounding and its gradients are no further from the
    fp32 ones than eager bf16's (compared by direction: with random weights and a small batch,
    bf16 gradients are only ~0.8 cosine-similar to fp32 ones, eager or compiled alike)."""
    plain, fast = _module_pair(channels_last=True, compile=True)
    batch = tiny_batch(h=32, w=32)

    def cos(a, b):
        return torch.nn.functional.cosine_similarity(a.flatten(), b.flatten(), 0).item()

    (l32, g32), (l32c, g32c) = _loss_and_grads(plain, batch), _loss_and_grads(fast, batch)
    assert abs(l32c.item() - l32.item()) <= 1e-4 * abs(l32.item())
    # Conv biases before a BatchNorm have zero gradient (rounding noise only): skipped.
    names = [n for n in g32 if g32[n].abs().max() >= 1e-4]
    assert all(cos(g32c[n], g32[n]) >= 0.999 for n in names)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        (l16, g16), (l16c, g16c) = _loss_and_grads(plain, batch), _loss_and_grads(fast, batch)
    assert abs(l16c.item() - l16.item()) <= 3e-2 * abs(l16.item())
    for n in names:
        assert cos(g16c[n], g32[n]) >= cos(g16[n], g32[n]) - 0.1, n


def test_test_loop_can_run_the_deployment_path():
    """``speed.inference``: the test loop runs ``compile_for_inference`` of the network; in
    fp32 it reports the metrics of the training forward."""
    import lightning as L

    plain, fast = _module_pair(inference={"precision": "fp32", "compile": False})
    batches = [tiny_batch(b=1, h=32, w=32) for _ in range(3)]
    results = []
    for module in (plain, fast):
        trainer = L.Trainer(accelerator="cpu", logger=False, enable_checkpointing=False,
                            enable_progress_bar=False, enable_model_summary=False)  # fmt: skip
        trainer.test(module, dataloaders=torch.utils.data.DataLoader(batches, batch_size=None),
                     verbose=False)  # fmt: skip
        results.append(module.test_results)
    assert fast.__dict__["_fast_predictor"] is not None
    assert plain.__dict__["_fast_predictor"] is None
    for key, value in results[0].items():
        if key != "s_per_clip":
            assert results[1][key] == pytest.approx(value, abs=1e-5, nan_ok=True), key


def _pair_batch(b: int = 2) -> dict:
    """``b`` train pairs of 16 x 16 clips, float64; an instance in both clips of each pair."""
    first, second = tiny_batch(b), tiny_batch(b)
    second["bev"] = random_bev(*second["bev"].shape, density=0.1, seed=1)
    for clip in (first, second):
        clip["instance"][:, 4:8, 4:8] = 3
        for key in ("bev", "disp", "cat"):
            clip[key] = clip[key].double()
    first["pair"] = second
    return first


def test_a_pair_batch_is_one_forward_of_2b_clips():
    """Base terms over both clips concatenated, L_ft on the halves, one BatchNorm update."""
    import copy

    from motionnet_pl.data.dataset import concat_clips
    from motionnet_pl.losses.consistency import ForegroundTemporalLoss

    def terms():
        return [ClassificationLoss(), StateLoss(), MotionLoss(), ForegroundTemporalLoss()]

    torch.manual_seed(0)
    module = make_module(terms()).double().train()
    reference = copy.deepcopy(module.net)
    batch = _pair_batch()

    loss = module.training_step(batch, 0)
    loss.backward()

    joint = concat_clips(batch, batch["pair"])
    assert joint["bev"].shape[0] == 4 and joint["clip_id"] == ["c0", "c1", "c0", "c1"]
    out = reference(joint["bev"])
    first, second = out.split(2)
    base, fg = terms()[:3], ForegroundTemporalLoss()
    want = sum(t.weight * t(out, joint) for t in base)
    want = want + fg.weight * fg(first, {**batch, "pair": {**batch["pair"], "outputs": second}})
    want.backward()

    assert loss.item() == pytest.approx(want.item(), rel=1e-12)
    for (name, p), q in zip(module.net.named_parameters(), reference.parameters(), strict=True):
        torch.testing.assert_close(p.grad, q.grad, rtol=1e-10, atol=1e-12, msg=name)
    norm = torch.nn.modules.batchnorm._BatchNorm
    bns = [m for m in module.net.modules() if isinstance(m, norm)]
    ref_bns = [m for m in reference.modules() if isinstance(m, norm)]
    assert bns and all(m.num_batches_tracked.item() == 1 for m in bns)
    for m, r in zip(bns, ref_bns, strict=True):
        torch.testing.assert_close(m.running_mean, r.running_mean)
        torch.testing.assert_close(m.running_var, r.running_var)


def test_a_pair_term_without_pairs_is_an_error():
    from motionnet_pl.losses.consistency import ForegroundTemporalLoss

    module = make_module([MotionLoss(), ForegroundTemporalLoss()])
    with pytest.raises(ValueError, match="data.pairs=true"):
        module.training_step(tiny_batch(), 0)


def test_mgda_balances_the_tasks_of_the_same_2b_batch():
    from motionnet_pl.losses.consistency import ForegroundTemporalLoss
    from motionnet_pl.optim.mgda import MGDA

    seen = []

    class Recording(MGDA):
        def combine(self, tasks, shared):
            seen.append([tuple(f.shape) for f in shared])
            return super().combine(tasks, shared)

    terms = [ClassificationLoss(), MotionLoss(), ForegroundTemporalLoss()]
    module = make_module(terms, mgda=Recording(fixed_tasks=["fg_temporal"])).double().train()
    module.training_step(_pair_batch(), 0).backward()
    assert seen == [[(4, 32, 16, 16)]]  # one shared feature map of all 2B clips
    bns = [m for m in module.net.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert all(m.num_batches_tracked.item() == 1 for m in bns)


def test_keep_freed_memory_is_set_by_the_training_process_when_asked(monkeypatch, caplog):
    """``speed.keep_freed_memory`` (on in ``speed=fast``): the train app applies
    ``utils.malloc.keep_freed_memory`` to its own process, and says so when it cannot."""
    from motionnet_pl import train as train_app
    from motionnet_pl.config.schema import validate_config
    from motionnet_pl.errors import ConfigError
    from motionnet_pl.utils import malloc
    from tests.helpers import compose_train

    calls = []
    monkeypatch.setattr(malloc, "keep_freed_memory", lambda: calls.append(1) or False)
    train_app.apply_process_settings(compose_train("trainer=cpu"))
    assert calls == []
    cfg = compose_train("speed=fast", "trainer=cpu")
    assert cfg.speed.keep_freed_memory is True
    with caplog.at_level("WARNING", logger="motionnet_pl.train"):
        train_app.apply_process_settings(cfg)
    assert calls == [1]
    assert "speed.keep_freed_memory: not applied" in caplog.text
    with pytest.raises(ConfigError, match="speed.keep_freed_memory"):
        validate_config(compose_train("speed.keep_freed_memory=maybe"))
