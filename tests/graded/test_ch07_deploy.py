"""Graded tests for chapter 7: the wire format, the history, the velocity clamp, kinematics, workspace, watchdog."""

import msgpack
import numpy as np
import pytest

REST = np.array([0.0, np.pi / 8, 0.0, -np.pi * 5 / 8, 0.0, np.pi * 3 / 4, np.pi / 4])


@pytest.fixture(scope="module")
def ch(load_chapter):
    return load_chapter(7)


@pytest.mark.ex7_1
@pytest.mark.points(2)
def test_pack_array_is_read_by_openpi(ch):
    from openpi_client import msgpack_numpy

    message = {"image": np.arange(12, dtype=np.uint8).reshape(2, 2, 3), "joints": np.linspace(0, 1, 7).astype(np.float32),
               "scale": np.float32(0.5), "prompt": "pick the toy"}
    back = msgpack_numpy.unpackb(msgpack.packb(message, default=ch.pack_array))
    assert back["image"].dtype == np.uint8 and np.array_equal(back["image"], message["image"])
    assert back["joints"].dtype == np.float32 and np.array_equal(back["joints"], message["joints"])
    assert back["scale"] == 0.5 and isinstance(back["scale"], np.float32) and back["prompt"] == "pick the toy"


@pytest.mark.ex7_1
@pytest.mark.points(1)
def test_pack_array_leaves_other_values_and_refuses_objects(ch):
    assert ch.pack_array("text") == "text" and ch.pack_array(3) == 3
    with pytest.raises(ValueError):
        ch.pack_array(np.array([object()]))


@pytest.mark.ex7_2
@pytest.mark.points(3)
def test_unpack_array_reads_openpi(ch):
    from openpi_client import msgpack_numpy

    message = {"mask": np.eye(4, dtype=bool), "state": np.arange(8, dtype=np.float64) / 7, "step": np.int64(3), "n": 2}
    back = msgpack.unpackb(msgpack_numpy.packb(message), object_hook=ch.unpack_array)
    assert back["mask"].dtype == np.bool_ and np.array_equal(back["mask"], message["mask"])
    assert back["state"].shape == (8,) and np.array_equal(back["state"], message["state"])
    assert back["step"] == 3 and isinstance(back["step"], np.int64) and back["n"] == 2


@pytest.mark.ex7_3
@pytest.mark.points(3)
def test_history_pads_the_start_with_the_first_step(ch):
    h = ch.History(4)
    h.append("a")
    assert h.window() == ["a", "a", "a", "a"]
    h.append("b")
    assert h.window() == ["a", "a", "a", "b"]
    for x in "cdef":
        h.append(x)
    assert h.window() == ["c", "d", "e", "f"]
    h.reset()
    h.append("z")
    assert h.window() == ["z"] * 4


@pytest.mark.ex7_4
@pytest.mark.points(3)
def test_clamp_step(ch):
    previous = np.zeros(7)
    command = np.array([0.1, -0.3, 0.0, 0.2, -0.05, 0.15, 1.0])
    clamped, moved = ch.clamp_step(command, previous, 0.15)
    np.testing.assert_allclose(clamped, [0.1, -0.15, 0.0, 0.15, -0.05, 0.15, 0.15])
    assert moved == [1, 3, 6]
    same, none = ch.clamp_step(previous + 0.01, previous, 0.15)
    assert none == [] and np.allclose(same, 0.01)


@pytest.mark.ex7_5
@pytest.mark.points(3)
def test_dh_link_and_forward_kinematics(ch):
    from lego_min.sim.panda import panda_tcp_position

    link = ch.dh_link(0.1, 0.2, np.pi / 2, 0.0)
    np.testing.assert_allclose(link, [[1, 0, 0, 0.1], [0, 0, -1, -0.2], [0, 1, 0, 0], [0, 0, 0, 1]], atol=1e-12)
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = REST + rng.normal(0, 0.5, 7)
        np.testing.assert_allclose(ch.tcp_position(q), panda_tcp_position(q), atol=1e-9)


@pytest.mark.ex7_6
@pytest.mark.points(3)
def test_workspace_violation_names_the_axis(ch):
    low, high = (0.15, -0.45, 0.0), (0.85, 0.45, 0.75)
    assert ch.workspace_violation(REST, low, high) is None
    low_table = ch.workspace_violation(REST, (0.15, -0.45, 0.2), high)
    assert low_table is not None and low_table.startswith("z") and "below" in low_table
    sideways = ch.workspace_violation(REST + np.r_[1.2, 0, 0, 0, 0, 0, 0], low, (0.85, 0.2, 0.75))
    assert sideways is not None and sideways.startswith("y") and "above" in sideways


@pytest.mark.ex7_7
@pytest.mark.points(3)
def test_watchdog(ch):
    assert ch.watchdog_reason(0.01, 0.03, 0.2, 0.25) is None
    assert "observation" in ch.watchdog_reason(0.5, 0.03, 0.2, 0.25)
    assert "answer" in ch.watchdog_reason(0.01, 0.4, 0.2, 0.25)
    assert ch.watchdog_reason(0.01, None, 0.2, 0.25) is not None
    assert "observation" in ch.watchdog_reason(0.5, None, 0.2, 0.25)  # a stale observation is the first reason
