"""The min-norm solver, the gradient normalisers and the MGDA hook in a training step."""

from __future__ import annotations

import functools

import lightning as L
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from motionnet_pl.losses.terms import ClassificationLoss, MotionLoss, StateLoss
from motionnet_pl.models.backbones.stpn import STPN
from motionnet_pl.models.heads import MotionNetHeads
from motionnet_pl.models.motionnet import MotionNet
from motionnet_pl.models.static import StaticModel
from motionnet_pl.optim.mgda import MGDA, gradient_normalizers, min_norm_two, min_norm_weights
from motionnet_pl.training.module import MotionNetModule
from tests.helpers import tiny_batch


def gram(vectors: torch.Tensor) -> torch.Tensor:
    return vectors @ vectors.T


def test_closed_form_for_two_vectors_by_hand():
    # a = (1, 0), b = (0, 1): the min-norm point is (0.5, 0.5), |.|^2 = 0.5.
    c, cost = min_norm_two(torch.tensor(1.0), torch.tensor(0.0), torch.tensor(1.0))
    assert c.item() == pytest.approx(0.5) and cost.item() == pytest.approx(0.5)
    # a = (2, 0), b = (1, 0): b is the closest point of the segment (c = 0).
    c, cost = min_norm_two(torch.tensor(4.0), torch.tensor(2.0), torch.tensor(1.0))
    assert c.item() == 0.0 and cost.item() == pytest.approx(1.0)
    # a = (1, 1), b = (1, -1): c = 0.5, the point (1, 0).
    w = min_norm_weights(gram(torch.tensor([[1.0, 1.0], [1.0, -1.0]])))
    assert w.tolist() == pytest.approx([0.5, 0.5])


def test_two_vectors_match_the_closed_form_min_on_the_segment():
    g = torch.Generator().manual_seed(0)
    for _ in range(20):
        v = torch.randn(2, 6, generator=g, dtype=torch.float64)
        w = min_norm_weights(gram(v))
        cs = torch.linspace(0, 1, 100001, dtype=torch.float64)
        pts = cs[:, None] * v[0] + (1 - cs[:, None]) * v[1]
        best = pts.pow(2).sum(1).argmin()
        assert w[0].item() == pytest.approx(cs[best].item(), abs=2e-5)


def brute_force_simplex(v: torch.Tensor, step: float = 0.0025) -> tuple[float, np.ndarray]:
    """Min of |w v|^2 over a grid on the 3-simplex."""
    n = round(1 / step)
    a = np.arange(n + 1) * step
    w0, w1 = np.meshgrid(a, a, indexing="ij")
    keep = w0 + w1 <= 1 + 1e-12
    w = np.stack([w0[keep], w1[keep], 1 - w0[keep] - w1[keep]], 1)
    costs = ((w @ v.numpy()) ** 2).sum(1)
    k = costs.argmin()
    return float(costs[k]), w[k]


@pytest.mark.parametrize("seed", range(6))
def test_three_vectors_match_brute_force_on_the_simplex(seed):
    g = torch.Generator().manual_seed(seed)
    v = torch.randn(3, 4, generator=g, dtype=torch.float64)
    w = min_norm_weights(gram(v), max_iter=2000)
    cost = float(w @ gram(v) @ w)
    brute, _ = brute_force_simplex(v)
    scale = float(gram(v).diagonal().max())
    assert cost <= brute + 1e-6 * scale
    assert cost == pytest.approx(brute, abs=1e-3 * scale)


def test_three_vectors_with_an_interior_solution():
    # Unit vectors 120 degrees apart: the origin is the centroid, weights 1/3 each.
    ang = torch.tensor([0.0, 2.0943951023931953, 4.1887902047863905], dtype=torch.float64)
    v = torch.stack([ang.cos(), ang.sin()], 1)
    w = min_norm_weights(gram(v), max_iter=2000)
    assert w.tolist() == pytest.approx([1 / 3] * 3, abs=2e-3)
    assert float(w @ gram(v) @ w) < 1e-5


@settings(max_examples=60, deadline=None)
@given(
    st.integers(min_value=1, max_value=5),
    st.integers(min_value=1, max_value=6),
    st.integers(min_value=0, max_value=2**31 - 1),
    st.floats(min_value=1e-3, max_value=1e3),
)
def test_solution_is_in_the_simplex_and_no_longer_than_any_task_gradient(t, d, seed, scale):
    g = torch.Generator().manual_seed(seed)
    v = torch.randn(t, d, generator=g, dtype=torch.float64) * scale
    G = gram(v)
    w = min_norm_weights(G, max_iter=50)
    assert (w >= 0).all()
    assert float(w.sum()) == pytest.approx(1.0, abs=1e-9)
    assert float(w @ G @ w) <= float(G.diagonal().min()) * (1 + 1e-9) + 1e-12


def test_non_finite_gradients_give_uniform_scales_and_bad_shapes_are_refused():
    G = torch.tensor([[1.0, float("nan"), 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    assert min_norm_weights(G).tolist() == pytest.approx([1 / 3] * 3)
    with pytest.raises(ValueError, match="square"):
        min_norm_weights(torch.zeros(2, 3))


def test_gradient_normalizers_by_hand():
    grads = torch.tensor([[3.0, 4.0], [0.0, 2.0]])
    losses = torch.tensor([2.0, 0.5])
    assert gradient_normalizers(grads, losses, "none").tolist() == [1.0, 1.0]
    assert gradient_normalizers(grads, losses, "l2").tolist() == [5.0, 2.0]
    assert gradient_normalizers(grads, losses, "loss").tolist() == [2.0, 0.5]
    assert gradient_normalizers(grads, losses, "loss+").tolist() == [10.0, 1.0]
    with pytest.raises(ValueError, match="normalization"):
        gradient_normalizers(grads, losses, "l1")


def test_combine_scales_by_hand_with_task_weights_and_fixed_tasks():
    f = torch.tensor([1.0, 2.0], requires_grad=True)
    losses = {
        "cls": f[0] * 1.0,  # gradient (1, 0)
        "motion": f[1] * 1.0,  # gradient (0, 1)
        "spatial": (f * f).sum(),  # fixed: added as it is
    }
    hook = MGDA(fixed_tasks=["spatial"], task_weights={"cls": 2.0})
    total, scales = hook.combine(losses, [f])
    assert set(scales) == {"cls", "motion"}
    assert scales["cls"].item() == pytest.approx(0.5) and scales["motion"].item() == 0.5
    assert total.item() == pytest.approx(2.0 * 0.5 * 1.0 + 0.5 * 2.0 + 5.0)


def test_hook_refuses_configurations_that_cannot_work():
    with pytest.raises(ValueError, match="normalization"):
        MGDA(normalization="max")
    with pytest.raises(ValueError, match="at least one task"):
        MGDA(fixed_tasks=["cls"]).check_tasks(["cls"])
    with pytest.raises(ValueError, match="task_weights"):
        MGDA(task_weights={"clss": 2.0}).check_tasks(["cls", "motion"])
    with pytest.raises(ValueError, match="backbone"):
        MotionNetModule(
            net=StaticModel(),
            losses=[MotionLoss()],
            optimizer=functools.partial(torch.optim.Adam, lr=1e-3),
            mgda=MGDA(),
        )


def test_an_mgda_training_step_changes_parameters_and_logs_scales_summing_to_one():
    torch.manual_seed(0)
    net = MotionNet(STPN(in_channels=13, num_frames=5), MotionNetHeads(in_channels=32))
    module = MotionNetModule(
        net=net,
        losses=[ClassificationLoss(), StateLoss(), MotionLoss()],
        optimizer=functools.partial(torch.optim.Adam, lr=1e-3),
        metrics={"border": 2},
        mgda=MGDA(task_weights={"cls": 2.0}),
    )
    before = {k: v.detach().clone() for k, v in module.named_parameters()}
    batch = tiny_batch()
    loader = torch.utils.data.DataLoader([batch], batch_size=None)
    trainer = L.Trainer(
        max_steps=1,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        accelerator="cpu",
        gradient_clip_val=1.0,
        accumulate_grad_batches=1,
        limit_val_batches=0,
    )
    trainer.fit(module, train_dataloaders=loader)
    logged = trainer.callback_metrics
    scales = [logged[f"train/mgda_scale_{t}"].item() for t in ("cls", "state", "motion")]
    assert all(s >= 0 for s in scales)
    assert sum(scales) == pytest.approx(1.0, abs=1e-5)
    after = dict(module.named_parameters())
    changed = [k for k in before if not torch.equal(before[k], after[k].detach())]
    assert any(k.startswith("net.backbone") for k in changed)
    assert any(k.startswith("net.heads") for k in changed)


def test_brute_force_helper_finds_a_vertex_when_one_is_optimal():
    # Sanity of the reference itself: v0 = 0 -> weight 1 on v0.
    v = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], dtype=torch.float64)
    cost, w = brute_force_simplex(v)
    assert cost == 0.0 and w.tolist() == pytest.approx([1.0, 0.0, 0.0])
