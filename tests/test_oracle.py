"""The oracle rung's input: the object's true state, encoded so that the policy's LayerNorm keeps it."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from lego_min.policy.oracle import ORACLE_DIM, OCTAVES, encode_state_vector, object_state_vector


def box_vertices(lx: float, ly: float, lz: float) -> np.ndarray:
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    return corners * [lx / 2, ly / 2, lz / 2]


def pose(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    matrix = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    matrix[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    matrix[:3, 3] = [x, y, z]
    return matrix


def test_state_vector_gives_centre_of_mass_extents_and_footprint_axis():
    vertices = box_vertices(0.10, 0.04, 0.02)  # long along its own x
    com_local = np.array([0.01, 0.0, 0.0])  # not at the mesh origin
    values = object_state_vector(pose(0.05, -0.02, 0.01, math.pi / 2), vertices, com_local)
    np.testing.assert_allclose(values[:3], [0.05, -0.02 + 0.01, 0.01], atol=1e-6)  # the com turned by the yaw
    np.testing.assert_allclose(values[3:6], [0.04, 0.10, 0.02], atol=1e-6)  # turned by 90 degrees: long along y
    # axis along y: 2θ = π, scaled by the elongation (8 corners: eigenvalues in the ratio 0.10² : 0.04²)
    elongation = (0.10**2 - 0.04**2) / (0.10**2 + 0.04**2)
    np.testing.assert_allclose(values[6:], [elongation * math.cos(math.pi), elongation * math.sin(math.pi)], atol=1e-6)


def test_a_round_footprint_has_no_axis_and_float32_poses_give_the_same_code():
    """A square footprint's long axis is undefined: the code must not jump between the training side's float64
    pose and the live env's float32 one (before the elongation weight it flipped sign on such frames)."""
    vertices = box_vertices(0.06, 0.06, 0.03)
    for yaw in np.linspace(0.0, math.pi, 7):
        exact = object_state_vector(pose(0.0, 0.0, 0.0, yaw), vertices, np.zeros(3))
        rounded = object_state_vector(pose(0.0, 0.0, 0.0, yaw).astype(np.float32).astype(np.float64), vertices, np.zeros(3))
        np.testing.assert_allclose(exact[6:], 0.0, atol=1e-5)
        np.testing.assert_allclose(encode_state_vector(exact), encode_state_vector(rounded), atol=1e-3)


def test_footprint_axis_is_the_same_for_a_half_turn():
    vertices = box_vertices(0.10, 0.04, 0.02)
    a = object_state_vector(pose(0, 0, 0, 0.3), vertices, np.zeros(3))
    b = object_state_vector(pose(0, 0, 0, 0.3 + math.pi), vertices, np.zeros(3))
    np.testing.assert_allclose(a, b, atol=1e-6)


def test_encoding_pairs_have_unit_norm_and_survive_layer_norm():
    rng = np.random.default_rng(0)
    values = rng.uniform(-0.2, 0.2, size=(50, 8)).astype(np.float32)
    encoded = encode_state_vector(values)
    assert encoded.shape == (50, ORACLE_DIM)
    sin, cos = encoded.reshape(50, 8, 2, OCTAVES)[:, :, 0], encoded.reshape(50, 8, 2, OCTAVES)[:, :, 1]
    np.testing.assert_allclose(sin**2 + cos**2, 1.0, atol=1e-5)
    # after the policy's LayerNorm, two different object states still give clearly different inputs
    normed = torch.nn.functional.layer_norm(torch.from_numpy(encoded), (ORACLE_DIM,))
    distances = torch.cdist(normed, normed) + torch.eye(50) * 1e3
    assert distances.min().item() > 0.1


def test_a_centimetre_moves_the_encoding():
    base = np.zeros(8, dtype=np.float32)
    moved = base.copy()
    moved[0] = 0.01
    assert np.linalg.norm(encode_state_vector(moved) - encode_state_vector(base)) > 0.3


@pytest.mark.parametrize("bad", [np.zeros(7), np.zeros((2, 9))])
def test_encoding_needs_eight_values(bad):
    with pytest.raises(ValueError):
        encode_state_vector(bad)


def test_fewer_octaves_give_a_smaller_smoother_encoding_and_the_runner_rebuilds_it():
    from lego_min.policy.oracle import oracle_dim
    from lego_min.policy.runner import load_frozen_encoder

    values = np.zeros((4, 8), dtype=np.float32)
    assert encode_state_vector(values, octaves=3).shape == (4, oracle_dim(3)) == (4, 48)
    base, moved = np.zeros(8, np.float32), np.zeros(8, np.float32)
    moved[0] = 0.01
    # the highest octave sets how far a centimetre moves the input: the 3-octave code moves 8x less
    step6 = np.linalg.norm(encode_state_vector(moved) - encode_state_vector(base))
    step3 = np.linalg.norm(encode_state_vector(moved, 3) - encode_state_vector(base, 3))
    assert 4 < step6 / step3 < 12
    encoder = load_frozen_encoder({"pooling": "oracle", "oracle_octaves": 3})
    assert encoder.octaves == 3 and encoder.dim == 48
    assert load_frozen_encoder({"pooling": "oracle"}).dim == ORACLE_DIM  # checkpoints from before the option
    with pytest.raises(ValueError, match="octave"):
        encode_state_vector(values, octaves=0)
