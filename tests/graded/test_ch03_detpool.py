"""Graded tests for chapter 3: patch masks, the DetPool attention mask, masked attention, pooling, invariance, boxes, MAE loss."""

import math

import numpy as np
import pytest
import torch

from lego_min.vision import ViT, ViTConfig, VisionEncoder, detpool_attention_mask, patch_mask_from_pixels
from lego_min.vision.mae import masked_patch_loss, normalise_patches

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def ch(load_chapter):
    return load_chapter(3)


@pytest.fixture(scope="module")
def vit():
    torch.manual_seed(0)
    return ViT(ViTConfig(image_size=64, width=64, depth=2, heads=2)).eval()


def _scene(seed=0, size=64):
    rng = np.random.default_rng(1000 + seed)  # not the seeds the tests scramble with
    images = rng.integers(0, 256, (2, size, size, 3), dtype=np.uint8)
    masks = np.zeros((2, size, size), bool)
    masks[0, 10:30, 20:45] = True
    masks[1, 40:44, 5:9] = True  # tiny: under the threshold everywhere, falls back to one patch
    return images, masks


# ---------------------------------------------------------------------------------------------- 3.1
@pytest.mark.ex3_1
@pytest.mark.points(2)
def test_patch_mask_hand_example(ch):
    mask = np.zeros((1, 32, 32), bool)
    mask[0, :16, :3] = True  # 48 of 256 pixels in patch 0
    mask[0, 20, 30] = True  # one pixel in patch 3
    assert ch.patch_mask(mask, 16, 0.1).tolist() == [[True, False, False, False]]
    assert ch.patch_mask(mask, 16, 0.0).tolist() == [[True, False, False, True]]
    assert ch.patch_mask(mask, 16, 0.2).tolist() == [[False, False, False, False]]
    assert ch.patch_mask(mask, 16, 48 / 256).tolist() == [[True, False, False, False]]  # exactly at the threshold


@pytest.mark.ex3_1
@pytest.mark.points(1)
def test_patch_mask_matches_library_row_major(ch):
    rng = np.random.default_rng(0)
    masks = rng.random((3, 64, 48)) < 0.08
    masks[1, 16:32, 32:48] = True  # patch row 1, column 2 -> index 1*3 + 2 = 5
    for threshold in (0.0, 0.05, 0.1, 0.5):
        mine = ch.patch_mask(masks, 16, threshold)
        assert mine.shape == (3, 12) and mine.dtype == bool
        np.testing.assert_array_equal(mine, patch_mask_from_pixels(masks, 16, threshold).numpy())
    assert ch.patch_mask(masks, 16, 0.9)[1, 5]


# ---------------------------------------------------------------------------------------------- 3.2
@pytest.mark.ex3_2
@pytest.mark.points(3)
def test_attention_mask_rule_and_no_empty_rows(ch):
    patch_mask = np.array([[True, False, False, True], [False] * 4, [True] * 4])
    allowed = np.asarray(ch.detpool_attention(patch_mask))
    assert allowed.shape == (3, 5, 5) and allowed.dtype == bool
    assert allowed.any(axis=-1).all(), "a fully masked row makes attention NaN"
    expected = np.array([[1, 1, 0, 0, 1], [1, 1, 0, 0, 1], [0, 0, 1, 1, 0], [0, 0, 1, 1, 0], [1, 1, 0, 0, 1]], bool)
    np.testing.assert_array_equal(allowed[0], expected)
    np.testing.assert_array_equal(allowed, detpool_attention_mask(torch.from_numpy(patch_mask))[:, 0].numpy())


# ---------------------------------------------------------------------------------------------- 3.3
@pytest.mark.ex3_3
@pytest.mark.points(2)
def test_masked_attention_matches_torch_and_never_mixes_the_two_sides(ch):
    generator = torch.Generator().manual_seed(1)
    q, k, v = (torch.randn(2, 6, 4, generator=generator) for _ in range(3))
    allowed = detpool_attention_mask(torch.tensor([[True, False, True, False, False], [False] * 5]))[:, 0]
    out = ch.masked_attention(q, k, v, allowed)
    assert out.shape == (2, 6, 4) and torch.isfinite(out).all()
    expected = torch.nn.functional.scaled_dot_product_attention(q, k, v, attn_mask=allowed)
    torch.testing.assert_close(out, expected, atol=1e-5, rtol=1e-5)
    # the invariance property, one layer deep: changing background keys and values moves no object output
    side = torch.tensor([True, True, False, True, False, False])  # CLS, patches 0 and 2 (first image)
    k2, v2 = k.clone(), v.clone()
    k2[0, ~side], v2[0, ~side] = 50.0, -50.0
    changed = ch.masked_attention(q, k2, v2, allowed)
    assert torch.equal(changed[0, side], out[0, side])
    assert not torch.allclose(changed[0, ~side], out[0, ~side])


@pytest.mark.ex3_3
@pytest.mark.points(1)
def test_masked_attention_gives_forbidden_keys_no_weight_at_all(ch):
    q = torch.zeros(1, 3, 2)  # equal scores everywhere: the mask alone decides the weights
    k = torch.zeros(1, 3, 2)
    v = torch.tensor([[[1.0, 0.0], [0.0, 1.0], [1e9, 1e9]]])
    allowed = torch.tensor([[[True, True, False], [True, True, False], [False, False, True]]])
    out = ch.masked_attention(q, k, v, allowed)
    torch.testing.assert_close(out[0, :2], torch.tensor([[0.5, 0.5], [0.5, 0.5]]))  # the 1e9 key gets no weight
    torch.testing.assert_close(out[0, 2], torch.tensor([1e9, 1e9]))


# ---------------------------------------------------------------------------------------------- 3.4
@pytest.mark.ex3_4
@pytest.mark.points(3)
def test_masked_mean_pool(ch):
    tokens = torch.arange(24, dtype=torch.float32).reshape(2, 4, 3)
    mask = torch.tensor([[True, False, True, False], [False] * 4])
    pooled = ch.masked_mean_pool(tokens, mask)
    assert pooled.shape == (2, 3)
    assert torch.allclose(pooled[0], (tokens[0, 0] + tokens[0, 2]) / 2)
    assert torch.equal(pooled[1], torch.zeros(3)), "no object patch -> the zero vector, not NaN"


# ---------------------------------------------------------------------------------------------- 3.5
@pytest.mark.ex3_5
@pytest.mark.points(2)
def test_invariance_gap_separates_detpool_from_mean(ch, vit):
    images, masks = _scene()
    detpool = ch.invariance_gap(VisionEncoder(vit, "detpool"), images, masks, np.random.default_rng(0))
    mean = ch.invariance_gap(VisionEncoder(vit, "mean"), images, masks, np.random.default_rng(0))
    assert isinstance(detpool, float) and isinstance(mean, float)
    assert detpool < 1e-5, "DetPool must not see pixels outside the object's patches"
    assert mean > 1e-2, "the scrambling must actually change the pixels outside the object's patches"


@pytest.mark.ex3_5
@pytest.mark.points(1)
def test_invariance_gap_keeps_the_object_patches(ch, vit):
    """Scrambling the object's own patches too would make even DetPool move: the gap must stay ~0 for a
    large object whose patches cover most of the image."""
    images, masks = _scene(1)
    masks[0] = False
    masks[0, 0:60, 0:60] = True
    assert ch.invariance_gap(VisionEncoder(vit, "detpool"), images, masks, np.random.default_rng(2)) < 1e-5


# ---------------------------------------------------------------------------------------------- 3.6
@pytest.mark.ex3_6
@pytest.mark.points(3)
def test_box_iou(ch):
    assert ch.box_iou((0, 0, 10, 10), (0, 0, 10, 10)) == pytest.approx(1.0)
    assert ch.box_iou((0, 0, 10, 10), (5, 0, 15, 10)) == pytest.approx(50 / 150)
    assert ch.box_iou((0, 0, 10, 10), (20, 20, 30, 30)) == 0.0
    assert ch.box_iou((0, 0, 4, 4), (1, 1, 3, 3)) == pytest.approx(4 / 16)


# ---------------------------------------------------------------------------------------------- 3.7
@pytest.mark.ex3_7
@pytest.mark.points(3)
def test_shift_box_to_exact_iou(ch):
    from lego_min.vision import box_iou

    box = np.array([20.0, 30.0, 60.0, 50.0])
    for iou in (0.9, 0.8, 0.6, 0.3):
        for angle in (0.0, 0.4, math.pi / 2, 2.5, -2.0):
            shifted = np.asarray(ch.shift_box_to_iou(box, iou, angle), dtype=float)
            assert shifted[2] - shifted[0] == pytest.approx(40) and shifted[3] - shifted[1] == pytest.approx(20)
            assert box_iou(box, shifted) == pytest.approx(iou, abs=1e-6)
            centre_move = (shifted[:2] + shifted[2:]) / 2 - (box[:2] + box[2:]) / 2
            assert np.dot(centre_move, [math.cos(angle), math.sin(angle)]) > 0, "moved the wrong way"


# ---------------------------------------------------------------------------------------------- 3.8
@pytest.mark.ex3_8
@pytest.mark.points(3)
def test_mae_loss_masked_patches_normalised_pixels(ch):
    torch.manual_seed(0)
    pred, patches = torch.randn(2, 6, 12), torch.rand(2, 6, 12) * 3 + 1
    masked = torch.tensor([[True, False, True, False, False, True], [False, True, True, True, False, False]])
    target, _, _ = normalise_patches(patches)
    expected = masked_patch_loss(pred, target, masked)
    assert ch.mae_loss(pred, patches, masked).item() == pytest.approx(expected.item(), rel=1e-5)
    # visible patches do not count, and a prediction equal to the normalised target costs nothing
    changed = pred.clone()
    changed[~masked] += 10
    assert ch.mae_loss(changed, patches, masked).item() == pytest.approx(expected.item(), rel=1e-5)
    assert ch.mae_loss(target, patches, masked).item() == pytest.approx(0.0, abs=1e-6)
