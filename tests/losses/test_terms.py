"""Loss terms against values worked out by hand on a 1 x 2 x 2 grid with 20 steps."""

import math

import pytest
import torch

from motionnet_pl.losses import ClassificationLoss, LossTerm, MotionLoss, StateLoss
from motionnet_pl.models.output import MotionNetOutput

S, H, W = 20, 2, 2
LN2, LN4, LN5 = math.log(2.0), math.log(4.0), math.log(5.0)


def _outputs(disp=None, cls=None, state=None) -> MotionNetOutput:
    return MotionNetOutput(
        disp=torch.zeros(1, S, 2, H, W) if disp is None else disp,
        cls=torch.zeros(1, 5, H, W) if cls is None else cls,
        state=torch.zeros(1, 2, H, W) if state is None else state,
    )


def _cat(cells: dict) -> torch.Tensor:
    cat = torch.zeros(1, 5, H, W)
    for (i, j), vec in cells.items():
        cat[0, :, i, j] = torch.tensor(vec)
    return cat


def _classification_case():
    # (0,0): background target, logits (ln 4, 0, 0, 0, 0): softmax (1/2, 1/8, 1/8, 1/8, 1/8),
    #        CE = -ln(1/2) = ln 2, weight 0.005.
    # (0,1): vehicle target, logits 0: softmax 1/5 each, CE = ln 5, weight 1.
    # (1,0): soft 50/50 background/vehicle (tie -> background weight 0.005), logits (ln 4, 0, ...):
    #        CE = -(0.5 ln(1/2) + 0.5 ln(1/8)) = 0.5 ln 2 + 1.5 ln 2 = 2 ln 2.
    # (1,1): empty (pedestrian target but masked out), logits 0.
    cls = torch.zeros(1, 5, H, W)
    cls[0, 0, 0, 0] = LN4
    cls[0, 0, 1, 0] = LN4
    cat = _cat(
        {
            (0, 0): [1, 0, 0, 0, 0],
            (0, 1): [0, 1, 0, 0, 0],
            (1, 0): [0.5, 0.5, 0, 0, 0],
            (1, 1): [0, 0, 1, 0, 0],
        }
    )
    non_empty = torch.tensor([[[True, True], [True, False]]])
    return cls, {"cat": cat, "non_empty": non_empty}


def test_classification_loss_by_hand():
    cls, batch = _classification_case()
    loss = ClassificationLoss()(_outputs(cls=cls), batch)
    expected = (0.005 * LN2 + 1.0 * LN5 + 0.005 * 2 * LN2) / 3
    assert loss.dim() == 0
    assert loss.item() == pytest.approx(expected, rel=1e-6)


def test_classification_loss_custom_weights():
    cls, batch = _classification_case()
    term = ClassificationLoss(weight=2.0, class_weights=(0.5, 3.0, 1.0, 1.0, 1.0))
    expected = (0.5 * LN2 + 3.0 * LN5 + 0.5 * 2 * LN2) / 3
    # The term returns the unweighted value; its weight is for the LightningModule.
    assert term(_outputs(cls=cls), batch).item() == pytest.approx(expected, rel=1e-6)
    assert term.weight == 2.0


def test_classification_loss_gradient():
    cls, batch = _classification_case()
    cls.requires_grad_(True)
    ClassificationLoss()(_outputs(cls=cls), batch).backward()
    # d/dz of w * CE / N = w * (softmax - target) / N; at (0,1): (1/3) * (0.2, -0.8, 0.2, 0.2, 0.2).
    expected = torch.tensor([0.2, -0.8, 0.2, 0.2, 0.2]) / 3
    torch.testing.assert_close(cls.grad[0, :, 0, 1], expected)
    torch.testing.assert_close(cls.grad[0, :, 1, 1], torch.zeros(5))  # empty cell


def test_state_loss_by_hand():
    # (0,0): logits (ln 3, 0): p = (3/4, 1/4), static target: CE = ln(4/3), weight 0.005.
    # (0,1): logits (ln 3, 0), moving target: CE = ln 4, weight 1.
    # (1,0): logits (0, 0), moving: CE = ln 2, weight 1.
    # (1,1): empty, moving, logits (ln 3, 0): masked out.
    state_logits = torch.zeros(1, 2, H, W)
    state_logits[0, 0, 0, 0] = state_logits[0, 0, 0, 1] = state_logits[0, 0, 1, 1] = math.log(3)
    state_logits.requires_grad_(True)
    batch = {
        "state": torch.tensor([[[0, 1], [1, 1]]]),
        "non_empty": torch.tensor([[[True, True], [True, False]]]),
    }
    loss = StateLoss()(_outputs(state=state_logits), batch)
    expected = (0.005 * math.log(4 / 3) + LN4 + LN2) / 3
    assert loss.item() == pytest.approx(expected, rel=1e-6)
    loss.backward()
    # (1,0): (softmax - onehot) / 3 = ((0.5, 0.5) - (0, 1)) / 3.
    torch.testing.assert_close(state_logits.grad[0, :, 1, 0], torch.tensor([0.5, -0.5]) / 3)
    torch.testing.assert_close(state_logits.grad[0, :, 1, 1], torch.zeros(2))


def _motion_case():
    # Relative offsets only at step 0, so the absolute prediction is that offset at every step.
    rel = torch.zeros(1, S, 2, H, W)
    rel[0, 0, :, 0, 0] = torch.tensor([0.5, 2.0])
    rel[0, 0, :, 1, 0] = torch.tensor([9.0, 9.0])
    rel[0, 0, :, 1, 1] = torch.tensor([1.0, -1.0])
    target = torch.zeros(1, S, 2, H, W)
    target[0, :, 0, 0, 1] = 3.0
    target[0, :, :, 1, 1] = torch.tensor([1.0, -1.0])
    valid = torch.zeros(1, S, H, W, dtype=torch.bool)
    valid[0, :10, 0, 0] = True  # first 10 steps only
    valid[0, :, 0, 1] = True
    valid[0, :, 1, 1] = True  # (1,0) never valid
    cat = _cat(
        {
            (0, 0): [0, 1, 0, 0, 0],
            (0, 1): [1, 0, 0, 0, 0],
            (1, 0): [0, 1, 0, 0, 0],
            (1, 1): [0, 0, 1, 0, 0],
        }
    )
    return rel, {"disp": target, "valid": valid, "cat": cat}


def test_motion_loss_absolute_by_hand():
    rel, batch = _motion_case()
    rel.requires_grad_(True)
    loss = MotionLoss()(_outputs(disp=rel), batch)
    # (0,0): error (0.5, 2.0): smooth L1 0.5 * 0.5^2 + (2.0 - 0.5) = 1.625, 10 valid steps, w 1.
    # (0,1): error (3, 0): 2.5 per step, 20 steps, background w 0.005.
    # (1,0): invalid. (1,1): exact, 20 entries.
    expected = (10 * 1.625 * 1.0 + 20 * 2.5 * 0.005 + 0.0) / (10 + 20 + 20)
    assert loss.item() == pytest.approx(expected, rel=1e-6)
    loss.backward()
    # Through the cumulative sum the step-0 offset of (0,0) feeds 10 valid steps:
    # d/dx = 10 * 0.5 / 50 (|x| < 1), d/dy = 10 * 1 / 50 (sign).
    torch.testing.assert_close(rel.grad[0, 0, :, 0, 0], torch.tensor([0.1, 0.2]))
    torch.testing.assert_close(rel.grad[0, :, :, 1, 0], torch.zeros(S, 2))


def test_motion_loss_direct_regression():
    rel, batch = _motion_case()
    loss = MotionLoss(absolute=False)(_outputs(disp=rel), batch)
    # disp compared as it is: (0,0) wrong at step 0 only (1.625); (0,1) as before (0.25 weighted);
    # (1,1) right at step 0, then 0 vs (1, -1) at 19 steps: 0.5 + 0.5 = 1 each, w 1.
    expected = (1.625 + 20 * 2.5 * 0.005 + 19 * 1.0) / 50
    assert loss.item() == pytest.approx(expected, rel=1e-6)


def test_no_non_empty_cell_gives_zero_and_backpropagates():
    cls, batch = _classification_case()
    batch["non_empty"] = torch.zeros(1, H, W, dtype=torch.bool)
    batch["state"] = torch.ones(1, H, W, dtype=torch.long)
    cls.requires_grad_(True)
    state = torch.zeros(1, 2, H, W, requires_grad=True)
    outputs = _outputs(cls=cls, state=state)
    total = ClassificationLoss()(outputs, batch) + StateLoss()(outputs, batch)
    assert total.item() == 0.0
    total.backward()
    assert torch.equal(cls.grad, torch.zeros_like(cls))
    assert torch.equal(state.grad, torch.zeros_like(state))


def test_no_valid_entry_gives_zero():
    rel, batch = _motion_case()
    batch["valid"] = torch.zeros(1, S, H, W, dtype=torch.bool)
    batch["disp"][0, 0, 0, 0, 0] = float("nan")  # masked-out garbage must not leak
    assert MotionLoss()(_outputs(disp=rel), batch).item() == 0.0


def test_weight_and_settings_validation():
    with pytest.raises(ValueError, match="'cls'.*weight"):
        ClassificationLoss(weight=-1.0)
    with pytest.raises(ValueError, match="'motion'.*weight"):
        MotionLoss(weight=float("nan"))
    with pytest.raises(ValueError, match="class_weights"):
        ClassificationLoss(class_weights=(1.0, 1.0))
    with pytest.raises(ValueError, match="state_weights"):
        StateLoss(state_weights=(1.0, -2.0))
    assert ClassificationLoss(weight=0).weight == 0.0


def test_shape_mismatch_is_named():
    cls, batch = _classification_case()
    with pytest.raises(ValueError, match=r"outputs\.cls"):
        ClassificationLoss()(_outputs(cls=cls[:, :4]), batch)


def test_interface():
    term = StateLoss(name="st")
    assert isinstance(term, LossTerm)
    assert term.name == "st" and term.weight == 1.0
    assert LossTerm.needs_pair is False and term.needs_pair is False
    assert [t().name for t in (ClassificationLoss, StateLoss, MotionLoss)] == [
        "cls",
        "state",
        "motion",
    ]
