"""Graded tests for chapter 4: windows, normalisation, delta actions, tokens, forward pass, loss, schedule."""

import math

import numpy as np
import pytest
import torch


@pytest.fixture(scope="module")
def ch(load_chapter):
    return load_chapter(4)


@pytest.mark.ex4_1
@pytest.mark.points(2)
def test_windows_pad_the_start(ch):
    history, chunk, valid = ch.window_indices(5, 1, 4, 3)
    assert np.asarray(history).tolist() == [0, 0, 0, 1]
    assert np.asarray(chunk).tolist() == [1, 2, 3] and np.asarray(valid).tolist() == [True, True, True]
    history, _, _ = ch.window_indices(50, 20, 16, 16)
    assert np.asarray(history).tolist() == list(range(5, 21))


@pytest.mark.ex4_1
@pytest.mark.points(1)
def test_windows_repeat_and_mask_the_end(ch):
    history, chunk, valid = ch.window_indices(5, 4, 4, 3)
    assert np.asarray(history).tolist() == [1, 2, 3, 4]
    assert np.asarray(chunk).tolist() == [4, 4, 4]
    assert np.asarray(valid).tolist() == [True, False, False]
    _, chunk, valid = ch.window_indices(1, 0, 16, 16)
    assert np.asarray(chunk).tolist() == [0] * 16 and np.asarray(valid).sum() == 1


@pytest.mark.ex4_2
@pytest.mark.points(2)
def test_normalisation_statistics(ch):
    x = np.array([[0.0, 1.0, 0.00], [2.0, 1.0, 0.08], [4.0, 1.0, 0.08]])
    offset, scale = ch.fit_offset_scale(x, minmax_dims=(2,))
    np.testing.assert_allclose(offset, [2.0, 1.0, 0.04], atol=1e-6)
    np.testing.assert_allclose(scale, [math.sqrt(8 / 3), 1e-3, 0.04], rtol=1e-5)  # std, floor, half-range
    assert offset.dtype == np.float32 and scale.dtype == np.float32
    z = (x - offset) / scale
    assert z[:, 2].min() == pytest.approx(-1) and z[:, 2].max() == pytest.approx(1)


@pytest.mark.ex4_2
@pytest.mark.points(1)
def test_normalisation_defaults_to_the_gripper_dimension(ch):
    rng = np.random.default_rng(0)
    x = rng.normal(size=(200, 8))
    offset, scale = ch.fit_offset_scale(x)
    np.testing.assert_allclose(offset[:7], x[:, :7].mean(0), atol=1e-5)
    assert scale[7] == pytest.approx((x[:, 7].max() - x[:, 7].min()) / 2, rel=1e-5)


@pytest.mark.ex4_3
@pytest.mark.points(3)
def test_delta_actions(ch):
    actions = np.arange(24, dtype=np.float32).reshape(3, 8)
    state = np.linspace(1, 8, 8).astype(np.float32)
    delta = ch.to_delta(actions, state)
    np.testing.assert_allclose(delta[:, :7], actions[:, :7] - state[:7])
    np.testing.assert_allclose(delta[:, 7], actions[:, 7])  # the gripper stays absolute
    batched = ch.to_delta(np.stack([actions, actions]), np.stack([state, 2 * state]))
    np.testing.assert_allclose(batched[1, :, :7], actions[:, :7] - 2 * state[:7])
    assert actions[0, 0] == 0  # the input is not modified


@pytest.mark.ex4_4
@pytest.mark.points(3)
def test_step_tokens_concatenate_cameras_and_state(ch):
    torch.manual_seed(0)
    vision, state = torch.randn(2, 5, 2, 6), torch.randn(2, 5, 8)
    norm = torch.nn.LayerNorm(6)
    mlp = torch.nn.Linear(2 * 6 + 8, 4)
    tokens = ch.step_tokens(vision, state, norm, mlp)
    assert tokens.shape == (2, 5, 4)
    expected = mlp(torch.cat([norm(vision[:, :, 0]), norm(vision[:, :, 1]), state], dim=-1))
    torch.testing.assert_close(tokens, expected)


def reference_step_tokens(vision, state, feature_norm, mlp):
    B, C = vision.shape[:2]
    return mlp(torch.cat([feature_norm(vision).reshape(B, C, -1), state], dim=-1))


@pytest.mark.ex4_5
@pytest.mark.points(3)
def test_forward_predicts_a_chunk_from_the_last_token(ch, monkeypatch):
    # graded on its own: the forward pass runs on the reference step tokens, not the student's Exercise 4.4
    monkeypatch.setattr(ch, "step_tokens", reference_step_tokens)
    torch.manual_seed(0)
    model = ch.ChapterPolicy(feature_dim=6, n_cams=2, history=4, chunk=3, width=16, depth=1, heads=2).eval()
    vision, state = torch.randn(2, 4, 2, 6), torch.randn(2, 4, 8)
    out = model(vision, state)
    assert out.shape == (2, 3, 8)
    # positions matter: swapping two history steps changes the prediction
    swapped = vision[:, [1, 0, 2, 3]], state[:, [1, 0, 2, 3]]
    assert not torch.allclose(model(*swapped), out)
    # the head reads the normalised last token
    with torch.no_grad():
        x = model.transformer(reference_step_tokens(vision, state, model.feature_norm, model.token_mlp) + model.pos_embed)
        torch.testing.assert_close(out, model.head(model.norm(x[:, -1])).view(2, 3, 8))


@pytest.mark.ex4_6
@pytest.mark.points(2)
def test_chunked_l1_loss_hand_case(ch):
    pred = torch.tensor([[[1.0, 2.0], [3.0, 4.0], [9.0, 9.0]]])
    target = torch.tensor([[[0.0, 0.0], [3.0, 2.0], [0.0, 0.0]]])
    mask = torch.tensor([[True, True, False]])
    assert ch.chunked_l1_loss(pred, target, mask).item() == pytest.approx(5 / 4)
    assert ch.chunked_l1_loss(pred, target, torch.ones(1, 3, dtype=torch.bool)).item() == pytest.approx(23 / 6)


@pytest.mark.ex4_6
@pytest.mark.points(1)
def test_chunked_l1_loss_ignores_masked_steps_and_has_gradients(ch):
    pred = torch.zeros(2, 4, 8, requires_grad=True)
    target = torch.ones(2, 4, 8)
    mask = torch.tensor([[True, False, False, False], [True, True, False, False]])
    loss = ch.chunked_l1_loss(pred, target, mask)
    assert loss.item() == pytest.approx(1.0)  # a per-entry mean, not diluted by masked steps
    loss.backward()
    assert (pred.grad[~mask] == 0).all() and (pred.grad[mask] != 0).all()


@pytest.mark.ex4_7
@pytest.mark.points(3)
def test_warmup_cosine_schedule(ch):
    assert ch.warmup_cosine(0, 100, 10) == pytest.approx(0.1)
    assert ch.warmup_cosine(4, 100, 10) == pytest.approx(0.5)
    assert ch.warmup_cosine(10, 100, 10) == pytest.approx(1.0)
    assert ch.warmup_cosine(55, 100, 10) == pytest.approx(0.5)
    assert ch.warmup_cosine(100, 100, 10) == pytest.approx(0.0, abs=1e-12)
    assert ch.warmup_cosine(100, 100, 10, min_ratio=0.1) == pytest.approx(0.1)
    values = [ch.warmup_cosine(s, 100, 10) for s in range(10, 101)]
    assert all(a >= b for a, b in zip(values, values[1:]))  # decays monotonically after the warm-up
