"""The consistency terms L_s, L_ft, L_bt on hand-built fields with hand-computed values."""

from __future__ import annotations

import math

import pytest
import torch

from motionnet_pl.data.grid import Grid
from motionnet_pl.losses.consistency import (
    BackgroundTemporalLoss,
    ForegroundTemporalLoss,
    SpatialConsistencyLoss,
    release_warp,
)
from motionnet_pl.models.output import MotionNetOutput

S = 20


def out(disp: torch.Tensor, relative: bool = True) -> MotionNetOutput:
    b, _, _, h, w = disp.shape
    return MotionNetOutput(
        disp=disp, cls=torch.zeros(b, 5, h, w), state=torch.zeros(b, 2, h, w), relative=relative
    )


def field(b: int = 1, h: int = 4, w: int = 4) -> torch.Tensor:
    return torch.zeros(b, S, 2, h, w)


def pair_batch(inst1, inst2, disp2) -> dict:
    return {"instance": inst1, "pair": {"instance": inst2, "outputs": out(disp2)}}


# ----------------------------------------------------------------------------- L_s


def test_spatial_is_zero_for_a_constant_field_on_an_instance():
    disp = field()
    inst = torch.zeros(1, 4, 4, dtype=torch.long)
    inst[0, 1:3, 1:4] = 3
    disp[0, :, 0, 1:3, 1:4] = 0.7  # same offset on every cell of instance 3
    disp[0, :, 1, 1:3, 1:4] = -0.2
    disp[0, :, 0, 0, 0] = 5.0  # a background cell differs: not part of any instance
    term = SpatialConsistencyLoss(pairs=False)
    assert term(out(disp), {"instance": inst}).item() == 0.0
    paired = SpatialConsistencyLoss(pairs=True)
    assert paired(out(disp), pair_batch(inst, inst, disp.clone())).item() == 0.0


def test_spatial_two_cells_and_raster_order_pairs():
    disp = field()
    inst = torch.zeros(1, 4, 4, dtype=torch.long)
    # Instance 7: two cells, x offsets 0 and 0.5 at every step:
    # smooth L1 0.5 * 0.5**2 = 0.125 in x, 0 in y -> mean over (step, coord) 0.0625.
    inst[0, 0, 0] = inst[0, 0, 1] = 7
    disp[0, :, 0, 0, 1] = 0.5
    # Instance 9: cells (1, 0), (1, 3), (2, 0) in raster order, x offsets 0, 1, 0: two pairs,
    # each |diff| 1 -> smooth L1 0.5 in x, 0 in y -> 0.25 per pair, instance value 0.25.
    inst[0, 1, 0] = inst[0, 1, 3] = inst[0, 2, 0] = 9
    disp[0, :, 0, 1, 3] = 1.0
    term = SpatialConsistencyLoss(pairs=False)
    assert term(out(disp), {"instance": inst}).item() == pytest.approx((0.0625 + 0.25) / 2)


def test_spatial_with_pairs_counts_instances_present_in_both_clips():
    disp1, disp2 = field(), field()
    inst1 = torch.zeros(1, 4, 4, dtype=torch.long)
    inst2 = torch.zeros(1, 4, 4, dtype=torch.long)
    inst1[0, 0, 0] = inst1[0, 0, 1] = 7
    disp1[0, :, 0, 0, 1] = 0.5  # 0.0625 in clip 1
    inst2[0, 2, 2] = inst2[0, 2, 3] = 7
    disp2[0, :, 1, 2, 3] = 3.0  # y diff 3: 3 - 0.5 = 2.5, mean over coords 1.25 in clip 2
    inst1[0, 3, 0] = inst1[0, 3, 1] = 9  # instance 9 only in clip 1: not counted
    disp1[0, :, 0, 3, 1] = 10.0
    term = SpatialConsistencyLoss(pairs=True)
    assert term.needs_pair
    value = term(out(disp1), pair_batch(inst1, inst2, disp2)).item()
    assert value == pytest.approx(0.0625 + 1.25)


def test_spatial_keeps_samples_of_a_batch_apart():
    disp = field(b=2)
    inst = torch.zeros(2, 4, 4, dtype=torch.long)
    inst[0, 0, 3] = 4  # one cell of instance 4 in sample 0 ...
    inst[1, 0, 0] = inst[1, 0, 1] = 4  # ... two in sample 1, with a 0.5 difference
    disp[1, :, 0, 0, 1] = 0.5
    disp[0, :, 0, 0, 3] = 9.0
    term = SpatialConsistencyLoss(pairs=False)
    # Two instances (one per sample); the single-cell one contributes 0.
    assert term(out(disp), {"instance": inst}).item() == pytest.approx(0.0625 / 2)


def test_spatial_acts_on_relative_offsets_of_a_direct_regression_head():
    absolute = field()
    inst = torch.zeros(1, 4, 4, dtype=torch.long)
    inst[0, 0, 0] = inst[0, 0, 1] = 1
    steps = torch.arange(1, S + 1, dtype=torch.float32)
    absolute[0, :, 0, 0, 0] = 0.1 * steps  # relative offsets 0.1 ...
    absolute[0, :, 0, 0, 1] = 0.6 * steps  # ... and 0.6: |diff| 0.5 at every step
    term = SpatialConsistencyLoss(pairs=False)
    value = term(out(absolute, relative=False), {"instance": inst}).item()
    assert value == pytest.approx(0.0625, rel=1e-5)


# ----------------------------------------------------------------------------- L_ft


def test_foreground_temporal_on_two_clips_with_known_means():
    disp1, disp2 = field(), field()
    inst1 = torch.zeros(1, 4, 4, dtype=torch.long)
    inst2 = torch.zeros(1, 4, 4, dtype=torch.long)
    # Instance 5: clip-1 x mean (0.1 + 0.3) / 2 = 0.2, clip-2 x mean 0.8: |diff| 0.6 ->
    # smooth L1 0.18 in x, 0 in y -> 0.09.
    inst1[0, 0, 0] = inst1[0, 1, 1] = 5
    disp1[0, :, 0, 0, 0] = 0.1
    disp1[0, :, 0, 1, 1] = 0.3
    inst2[0, 0, 1] = 5
    disp2[0, :, 0, 0, 1] = 0.8
    # Instance 8: y means 0 and 2: smooth L1 1.5 in y -> 0.75.
    inst1[0, 3, 3] = 8
    inst2[0, 3, 2] = inst2[0, 2, 2] = 8
    disp2[0, :, 1, 3, 2] = 2.0
    disp2[0, :, 1, 2, 2] = 2.0
    # Instance 6 is only in clip 1, instance 2 only in clip 2: left out.
    inst1[0, 2, 0] = 6
    disp1[0, :, :, 2, 0] = 4.0
    inst2[0, 3, 0] = 2
    disp2[0, :, :, 3, 0] = -4.0
    term = ForegroundTemporalLoss()
    value = term(out(disp1), pair_batch(inst1, inst2, disp2)).item()
    assert value == pytest.approx((0.09 + 0.75) / 2)


def test_foreground_temporal_is_zero_without_common_instances_and_needs_a_pair():
    disp = field()
    inst1 = torch.zeros(1, 4, 4, dtype=torch.long)
    inst2 = torch.zeros(1, 4, 4, dtype=torch.long)
    inst1[0, 0, 0] = 1
    inst2[0, 0, 0] = 2
    term = ForegroundTemporalLoss()
    assert term(out(disp), pair_batch(inst1, inst2, disp + 1.0)).item() == 0.0
    with pytest.raises(ValueError, match="needs train pairs"):
        term(out(disp), {"instance": inst1})


# ----------------------------------------------------------------------------- L_bt

GRID = Grid(x_range=(-2.0, 2.0), y_range=(-2.0, 2.0))  # 16 x 16 cells of 0.25 m, centred


def pose(yaw: float = 0.0, tx: float = 0.0, ty: float = 0.0) -> torch.Tensor:
    m = torch.eye(4, dtype=torch.float64)
    c, s = math.cos(yaw), math.sin(yaw)
    m[0, 0], m[0, 1], m[1, 0], m[1, 1] = c, -s, s, c
    m[0, 3], m[1, 3] = tx, ty
    return m[None]


def bt_batch(rel2: torch.Tensor, pose1, pose2, cat2=None, non_empty2=None) -> dict:
    h = w = 16
    cat = torch.zeros(1, 5, h, w)
    cat[:, 0] = 1.0
    ones = torch.ones(1, h, w, dtype=torch.bool)
    return {
        "cat": cat,
        "non_empty": ones,
        "sensor_to_global": pose1,
        "pair": {
            "cat": cat.clone() if cat2 is None else cat2,
            "non_empty": ones.clone() if non_empty2 is None else non_empty2,
            "sensor_to_global": pose2,
            "outputs": out(rel2),
        },
    }


def shifted_clip(rel1: torch.Tensor, cells: int) -> torch.Tensor:
    """Clip 2 seen from a sensor ``cells`` cells further along +x: cell i is clip 1's i+cells,
    its steps 0..18 are clip 1's steps 1..19."""
    rel2 = torch.randn_like(rel1)  # step 19 and the cells that leave the grid: anything
    rel2[:, : S - 1, :, : 16 - cells] = rel1[:, 1:, :, cells:]
    return rel2


@pytest.mark.parametrize("mode", ["bilinear", "nearest"])
def test_background_temporal_is_zero_for_an_exact_integer_translation(mode):
    rel1 = torch.randn(1, S, 2, 16, 16, generator=torch.Generator().manual_seed(0))
    rel2 = shifted_clip(rel1, 2)
    term = BackgroundTemporalLoss(grid=GRID, mode=mode)
    value = term(out(rel1), bt_batch(rel2, pose(), pose(tx=0.5))).item()
    assert value == pytest.approx(0.0, abs=1e-6)


def test_background_temporal_value_of_one_perturbed_cell():
    rel1 = torch.randn(1, S, 2, 16, 16, generator=torch.Generator().manual_seed(1))
    rel2 = shifted_clip(rel1, 2)
    rel2[0, 0, 0, 5, 5] += 0.5  # clip 2's cumulative x is off by 0.5 at all 19 steps
    term = BackgroundTemporalLoss(grid=GRID)
    value = term(out(rel1), bt_batch(rel2, pose(), pose(tx=0.5))).item()
    # smooth L1 0.125 at each of 19 steps of one cell, over 14 x 16 compared cells x 19 steps
    # (clip-2 rows 14 and 15 come from outside clip 1's grid: class 0 there, not compared).
    assert value == pytest.approx(0.125 / (14 * 16), rel=1e-4)


def test_background_temporal_rotates_positions_and_vectors():
    rel1 = torch.randn(1, S, 2, 16, 16, generator=torch.Generator().manual_seed(2))
    # Sensor 2 yawed by +90 degrees: a clip-2 point p2 is at R p2 = (-y2, x2) in clip 1, so
    # clip-2 cell (i, j) is clip-1 cell (15 - j, i); vectors turn by R^T: (vx, vy) -> (vy, -vx).
    i, j = torch.meshgrid(torch.arange(16), torch.arange(16), indexing="ij")
    src = rel1[0, 1:][:, :, 15 - j, i]  # [19, 2, 16, 16]
    rel2 = torch.randn_like(rel1)
    rel2[0, : S - 1, 0] = src[:, 1]
    rel2[0, : S - 1, 1] = -src[:, 0]
    term = BackgroundTemporalLoss(grid=GRID)
    batch = bt_batch(rel2, pose(), pose(yaw=math.pi / 2))
    assert term(out(rel1), batch).item() == pytest.approx(0.0, abs=1e-5)
    wrong = bt_batch(rel2, pose(), pose(yaw=-math.pi / 2))
    assert term(out(rel1), wrong).item() > 0.1


def test_background_temporal_compares_only_cells_with_the_same_one_hot_class():
    rel1 = torch.zeros(1, S, 2, 16, 16)
    rel2 = torch.zeros(1, S, 2, 16, 16)
    rel2[0, 0, 0] = 0.5  # every cell of clip 2 disagrees by 0.5
    cat2 = torch.zeros(1, 5, 16, 16)
    cat2[:, 0] = 1.0
    cat2[0, :, 0:2] = 0.0
    cat2[0, 1, 0:2] = 1.0  # rows 0, 1: vehicle in clip 2, background in clip 1
    cat2[0, :, 2] = 0.0
    cat2[0, 0, 2] = 0.6  # row 2: soft label, left out
    cat2[0, 1, 2] = 0.4
    non_empty2 = torch.ones(1, 16, 16, dtype=torch.bool)
    non_empty2[0, 3] = False  # row 3: empty in clip 2
    term = BackgroundTemporalLoss(grid=GRID)
    batch = bt_batch(rel2, pose(), pose(), cat2=cat2, non_empty2=non_empty2)
    # Each compared cell: smooth L1 0.125 at each step; the mean is 0.125 whatever the count.
    assert term(out(rel1), batch).item() == pytest.approx(0.125)
    cat2[0, 1] = 1.0
    cat2[0, 0] = 0.0  # now every cell disagrees in class: nothing compared
    assert term(out(rel1), batch).item() == 0.0


def test_background_temporal_refuses_a_grid_of_another_size_and_bad_mode():
    term = BackgroundTemporalLoss(grid=Grid())  # 256 x 256
    rel = torch.zeros(1, S, 2, 16, 16)
    with pytest.raises(ValueError, match="16 x 16"):
        term(out(rel), bt_batch(rel, pose(), pose()))
    with pytest.raises(ValueError, match="mode"):
        BackgroundTemporalLoss(grid=GRID, mode="bicubic")


def test_terms_are_vectorised_and_differentiable_on_a_batch():
    g = torch.Generator().manual_seed(3)
    rel1 = torch.randn(2, S, 2, 16, 16, generator=g, requires_grad=True)
    rel2 = torch.randn(2, S, 2, 16, 16, generator=g)
    inst = torch.randint(0, 4, (2, 16, 16), generator=g)
    batch = bt_batch(rel2[:1], pose(), pose(tx=0.25))
    batch = {k: (torch.cat([v, v]) if torch.is_tensor(v) else v) for k, v in batch.items()}
    batch["pair"] = {
        k: (torch.cat([v, v]) if torch.is_tensor(v) else v) for k, v in batch["pair"].items()
    }
    batch["pair"]["outputs"] = out(rel2)
    batch["instance"] = inst
    batch["pair"]["instance"] = inst.clone()
    total = sum(
        t(out(rel1), batch)
        for t in (SpatialConsistencyLoss(), ForegroundTemporalLoss(), BackgroundTemporalLoss(GRID))
    )
    total.backward()
    assert torch.isfinite(rel1.grad).all() and rel1.grad.abs().sum() > 0


def test_spatial_under_bf16_autocast_gives_the_fp32_value():
    """bf16 mixed precision (speed=bf16) feeds bf16 offsets; the segment sums stay fp32."""
    disp = field()
    inst = torch.zeros(1, 4, 4, dtype=torch.long)
    inst[0, 0, 0] = inst[0, 0, 1] = 7
    disp[0, :, 0, 0, 1] = 0.5  # one instance, two cells: 0.0625 as in the two-cell case
    term = SpatialConsistencyLoss(pairs=False)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        value = term(out(disp.bfloat16()), {"instance": inst})
    assert value.dtype == torch.float32
    assert value.item() == pytest.approx(0.0625)


def test_spatial_and_foreground_are_zero_without_any_instance():
    """Only instance cells enter the segment tables; with none at all both terms give 0."""
    disp = field().requires_grad_(True)
    none = torch.zeros(1, 4, 4, dtype=torch.long)
    batch = {"instance": none, "pair": {"instance": none, "outputs": out(disp)}}
    for term in (SpatialConsistencyLoss(), ForegroundTemporalLoss()):
        value = term(out(disp), batch)
        value.backward()
        assert value.item() == 0.0


def test_full_segment_tables_give_the_compact_values(monkeypatch):
    """On an accelerator the tables keep every cell (no data-dependent size, no host sync);
    on a CPU only instance cells. Both give the same values and gradients, also with no
    instance at all."""
    import motionnet_pl.losses.consistency as consistency

    g = torch.Generator().manual_seed(5)
    rel1 = torch.randn(2, S, 2, 8, 8, generator=g)
    rel2 = torch.randn(2, S, 2, 8, 8, generator=g)
    inst1 = torch.randint(0, 4, (2, 8, 8), generator=g) * (torch.rand(2, 8, 8, generator=g) > 0.5)
    inst2 = torch.randint(0, 4, (2, 8, 8), generator=g)
    terms = (
        SpatialConsistencyLoss(),
        SpatialConsistencyLoss(pairs=False),
        ForegroundTemporalLoss(),
    )

    def values(inst_a, inst_b):
        rows = []
        for term in terms:
            x = rel1.clone().requires_grad_(True)
            v = term(out(x), pair_batch(inst_a, inst_b, rel2))
            (grad,) = torch.autograd.grad(v, x, allow_unused=True)
            rows.append((v.detach(), torch.zeros_like(x) if grad is None else grad))
        return rows

    for inst_a, inst_b in ((inst1, inst2), (torch.zeros_like(inst1), torch.zeros_like(inst2))):
        compact = values(inst_a, inst_b)
        monkeypatch.setattr(consistency, "compact_segments", lambda device: False)
        full = values(inst_a, inst_b)
        monkeypatch.undo()
        for (vc, gc), (vf, gf) in zip(compact, full, strict=True):
            torch.testing.assert_close(vf, vc, atol=1e-6, rtol=1e-5)
            torch.testing.assert_close(gf, gc, atol=1e-6, rtol=1e-5)
    assert any(v.item() > 0 for v, _ in compact) is False  # the second case has no instance
    assert all(v.item() > 0 for v, _ in values(inst1, inst2))


# The release's warp (warp="release"): hand-made marker cases.
def test_release_warp_moves_the_field_with_the_x_translation_reversed():
    # M = pose2^-1 pose1 translates by (0.5, 0.25) m = (2, 1) cells. The rigid warp puts a
    # clip-1 cell (6, 7) at (8, 8) in clip 2; the release's at (6 - 2, 7 + 1) = (4, 8).
    marker = torch.zeros(1, 1, 2, 16, 16)
    marker[0, 0, :, 6, 7] = torch.tensor([1.0, 0.5])
    cls = torch.zeros(1, 16, 16)
    cls[0, 6, 7] = 2.0
    pose2 = pose(tx=-0.5, ty=-0.25)
    moved, cls_moved = release_warp(marker, cls, pose(), pose2, GRID)
    assert moved[0, 0, :, 4, 8].tolist() == [1.0, 0.5]
    assert moved.abs().sum().item() == pytest.approx(1.5)
    assert cls_moved[0, 4, 8] == 2.0 and cls_moved.sum() == 2.0
    term = BackgroundTemporalLoss(grid=GRID)
    sample, _ = term._sampling_grid(pose(), pose2, 16, 16, torch.float32)
    rigid = torch.nn.functional.grid_sample(marker[:, 0], sample, align_corners=False)
    assert rigid[0, :, 8, 8].tolist() == [1.0, 0.5]


def test_release_warp_ignores_the_rotation_for_positions_and_turns_vectors_by_its_transpose():
    # Sensor 2 yawed by +90 degrees, no translation: M's rotation is R(-90); the release keeps
    # the marker where it is and turns (1, 0) by R(-90)^T = R(+90): (0, 1). (The rigid warp
    # moves the cell and turns the vector by R(-90): see the test above of the rigid term.)
    marker = torch.zeros(1, 1, 2, 16, 16)
    marker[0, 0, 0, 6, 7] = 1.0
    moved, _ = release_warp(marker, torch.zeros(1, 16, 16), pose(), pose(yaw=math.pi / 2), GRID)
    torch.testing.assert_close(moved[0, 0, :, 6, 7], torch.tensor([0.0, 1.0]), atol=1e-6, rtol=0)
    assert moved.abs().sum().item() == pytest.approx(1.0, abs=1e-5)


def test_release_warp_rotates_the_class_map_about_image_pixel_119_5():
    # 256 x 256 grid. Image pixel (col, row) = (i, 255 - j), metric g = 0.25 * (q - 119.5).
    # Sensor 2 yawed by -90 degrees: M's rotation R(+90); output g samples R g. The clip-1
    # marker at image (129, 119), g1 = (2.375, -0.125), appears where R g = g1:
    # g = R^T g1 = (-0.125, -2.375) -> image (119, 110) -> cell (119, 145).
    cls = torch.zeros(1, 256, 256)
    cls[0, 129, 255 - 119] = 3.0
    field = torch.zeros(1, 1, 2, 256, 256)
    _, moved = release_warp(field, cls, pose(), pose(yaw=-math.pi / 2), Grid())
    assert moved[0, 119, 145] == 3.0 and moved.sum() == 3.0
    # About the grid's own centre (pixel 127.5) it would be (127, 137): another place.
    assert moved[0, 127, 137] == 0.0


def test_release_term_value_matches_the_release_on_hand_cases():
    rel1 = torch.randn(1, S, 2, 16, 16, generator=torch.Generator().manual_seed(4))
    # Sensor 2 is 0.5 m along +x: the rigid warp matches clip-2 cell i with clip-1 cell i + 2,
    # the release with clip-1 cell i - 2.
    rel2 = torch.randn_like(rel1)
    rel2[:, : S - 1, :, 2:] = rel1[:, 1:, :, :14]
    release = BackgroundTemporalLoss(grid=GRID, warp="release")
    rigid = BackgroundTemporalLoss(grid=GRID)
    batch = bt_batch(rel2, pose(), pose(tx=0.5))
    assert release(out(rel1), batch).item() == pytest.approx(0.0, abs=1e-6)
    assert rigid(out(rel1), batch).item() > 0.1
    # Its mask keeps a non-empty clip-2 cell with a soft label where clip 1 has none either:
    # one such cell, cumulative x 0.1 k apart at step k = 1..19 (the release's 19 steps):
    # (sum_{k<=9} 0.5 (0.1 k)^2 + sum_{k>=10} (0.1 k - 0.5)) / 19 = (1.425 + 9.5) / 19.
    rel1 = torch.zeros(1, S, 2, 16, 16)
    rel1[0, 1:, 0, 5, 5] = 0.1
    soft = torch.zeros(1, 5, 16, 16)
    soft[0, 0, 5, 5] = soft[0, 1, 5, 5] = 0.5
    only = torch.zeros(1, 16, 16, dtype=torch.bool)
    only[0, 5, 5] = True
    batch = bt_batch(torch.zeros_like(rel1), pose(), pose(), cat2=soft, non_empty2=only)
    batch["cat"], batch["non_empty"] = soft.clone(), only.clone()
    assert release(out(rel1), batch).item() == pytest.approx((1.425 + 9.5) / 19, rel=1e-5)
    assert rigid(out(rel1), batch).item() == 0.0
    with pytest.raises(ValueError, match="warp must be one of"):
        BackgroundTemporalLoss(grid=GRID, warp="mirror")
