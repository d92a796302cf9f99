"""Jitter suppression on hand-built cells (1 x 1 x 5 grid, 20 steps)."""

import pytest
import torch

from motionnet_pl.models.postprocess import DEFAULT_JITTER, JitterSettings, suppress_jitter

S = 20
FG, BG = 1, 0
MOVING, STATIC = 1, 0


def _case():
    """Five cells along W; displacement (x, y) constant over the steps unless said.

    0: vehicle, moving, 1 s norm 1.0            -> kept by every rule
    1: background, moving, norm 1.0              -> class rule
    2: vehicle, static, norm 1.0                 -> state rule
    3: vehicle, moving, norm exactly 0.2 at 1 s  -> norm rule (<= 0.2), all steps zeroed
       although its earlier steps are large
    4: vehicle, moving, norm 0.25                -> kept
    """
    disp = torch.zeros(1, S, 2, 1, 5)
    disp[0, :, 0, 0, 0] = 0.6
    disp[0, :, 1, 0, 0] = 0.8
    disp[0, :, 0, 0, 1] = 1.0
    disp[0, :, 1, 0, 2] = -1.0
    disp[0, :-1, 0, 0, 3] = 3.0
    disp[0, -1, 0, 0, 3] = 0.2
    disp[0, :, 1, 0, 4] = 0.25
    cls_pred = torch.tensor([FG, BG, FG, FG, FG])
    state_pred = torch.tensor([MOVING, MOVING, STATIC, MOVING, MOVING])
    cls = torch.nn.functional.one_hot(cls_pred, 5).T.float()[None, :, None] * 3.0
    state = torch.nn.functional.one_hot(state_pred, 2).T.float()[None, :, None] * 3.0
    return disp, cls, state


def _kept(out: torch.Tensor, disp: torch.Tensor) -> list[bool]:
    """Per cell: all steps unchanged (True) or all zero (False); anything else fails."""
    kept = []
    for j in range(disp.shape[-1]):
        if torch.equal(out[..., j], disp[..., j]):
            kept.append(True)
        else:
            assert torch.equal(out[..., j], torch.zeros_like(disp[..., j]))
            kept.append(False)
    return kept


def test_all_rules():
    disp, cls, state = _case()
    before = disp.clone()
    out = suppress_jitter(disp, cls, state)
    assert _kept(out, disp) == [True, False, False, False, True]
    assert torch.equal(disp, before)  # input untouched


def test_rules_switch_off():
    disp, cls, state = _case()
    assert _kept(suppress_jitter(disp, cls, state, use_class=False), disp) == [
        True,
        True,
        False,
        False,
        True,
    ]
    assert _kept(suppress_jitter(disp, cls, state, use_state=False), disp) == [
        True,
        False,
        True,
        False,
        True,
    ]
    assert _kept(suppress_jitter(disp, cls, state, min_norm=None), disp) == [
        True,
        False,
        False,
        True,
        True,
    ]
    assert _kept(suppress_jitter(disp, cls, None), disp) == [True, False, True, False, True]
    assert _kept(suppress_jitter(disp, cls, state, False, False, None), disp) == [True] * 5
    # A higher threshold also removes cell 4 (0.25 <= 0.3) but not cell 0 (1.0).
    assert _kept(suppress_jitter(disp, cls, state, min_norm=0.3), disp) == [
        True,
        False,
        False,
        False,
        False,
    ]


def test_shape_errors():
    disp, cls, state = _case()
    with pytest.raises(ValueError, match="cls_logits"):
        suppress_jitter(disp, cls[..., :4], state)
    with pytest.raises(ValueError, match="state_logits"):
        suppress_jitter(disp, cls, state[:, :1])
    with pytest.raises(ValueError, match="abs_disp"):
        suppress_jitter(disp[:, :, :1], cls, state)


def test_jitter_settings_are_the_defaults_of_suppress_jitter():
    assert DEFAULT_JITTER == JitterSettings(use_class=True, use_state=True, min_norm=0.2)
    disp, cls, state = _case()
    by_default = suppress_jitter(disp, cls, state)
    given = suppress_jitter(disp, cls, state, **JitterSettings.from_config(None).as_kwargs())
    assert torch.equal(by_default, given)
    assert _kept(given, disp) == [True, False, False, False, True]  # every rule on (_case)


def test_jitter_settings_from_a_postprocess_config():
    st = JitterSettings.from_config({"use_class": False, "min_norm": None})
    assert st == JitterSettings(use_class=False, use_state=True, min_norm=None)
    assert JitterSettings.from_config(st) is st
    with pytest.raises(ValueError, match=r"postprocess: unknown key\(s\) \['min_nrom'\]"):
        JitterSettings.from_config({"min_nrom": 0.3})
