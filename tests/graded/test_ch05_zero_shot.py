"""Graded tests for chapter 5: statistics and bookkeeping of the zero-shot evaluation."""

import itertools

import numpy as np
import pytest


@pytest.fixture(scope="module")
def ch(load_chapter):
    return load_chapter(5)


def _episodes(outcomes):
    return [{"object_id": o, "placement": j, "success": bool(s)} for o, seq in outcomes.items() for j, s in enumerate(seq)]


@pytest.mark.ex5_1
@pytest.mark.points(2)
def test_wilson_interval_hand_values(ch):
    lo, hi = ch.wilson_interval(8, 16)
    assert lo == pytest.approx(0.2800, abs=5e-4) and hi == pytest.approx(0.7200, abs=5e-4)
    lo, hi = ch.wilson_interval(0, 16)
    assert lo == 0.0 and hi == pytest.approx(0.1936, abs=5e-4)  # not the zero-width normal interval
    lo, hi = ch.wilson_interval(16, 16)
    assert hi == 1.0 and lo == pytest.approx(0.8064, abs=5e-4)
    lo, hi = ch.wilson_interval(3, 10)
    assert lo == pytest.approx(0.1078, abs=5e-4) and hi == pytest.approx(0.6032, abs=5e-4)


@pytest.mark.ex5_1
@pytest.mark.points(1)
def test_wilson_interval_shrinks_with_trials_and_grows_with_z(ch):
    width = lambda k, n, z=1.959964: np.subtract(*ch.wilson_interval(k, n, z)[::-1])
    assert width(80, 160) < width(8, 16)
    assert width(8, 16, z=2.576) > width(8, 16)


@pytest.mark.ex5_2
@pytest.mark.points(3)
def test_grid_is_the_papers_4x4_with_seeded_yaws(ch):
    grid = ch.grid_placements(seed=3)
    assert len(grid) == 16
    offsets = (-0.075, -0.025, 0.025, 0.075)
    assert [(x, y) for x, y, _ in grid] == list(itertools.product(offsets, offsets))
    yaws = np.array([yaw for _, _, yaw in grid])
    assert np.all(yaws >= 0.0) and np.all(yaws < 2 * np.pi) and len(set(yaws.round(6))) == 16
    assert np.allclose(yaws, np.random.default_rng(3).uniform(0.0, 2 * np.pi, size=16))  # as lego_min.sim.evaluation_grid
    assert grid == ch.grid_placements(seed=3)
    assert not np.allclose(yaws, [yaw for _, _, yaw in ch.grid_placements(seed=4)])


@pytest.mark.ex5_3
@pytest.mark.points(3)
def test_action_schedule_replans_every_execute_steps(ch):
    chunks = [np.arange(16)[:, None] + 100 * i + np.zeros((16, 8)) for i in range(3)]
    applied = [int(ch.action_at(t, chunks, 4)[0]) for t in range(12)]
    assert applied == [0, 1, 2, 3, 100, 101, 102, 103, 200, 201, 202, 203]
    assert int(ch.action_at(2, chunks, 1)[0]) == 200  # execute 1: always the first action of the newest chunk
    assert ch.action_at(3, chunks, 16).shape == (8,)
    with pytest.raises(IndexError):
        ch.action_at(12, chunks, 4)
    with pytest.raises(ValueError):
        ch.action_at(0, chunks, 17)


class _Counter:
    """A world whose observation is the number of steps taken; success once `goal` steps are done."""

    def __init__(self, goal=None):
        self.goal, self.t, self.sent = goal, 0, []

    def reset(self):
        self.t, self.sent = 0, []
        return 0

    def step(self, action):
        self.sent.append(np.array(action))
        self.t += 1
        return self.t, self.goal is not None and self.t >= self.goal


@pytest.fixture
def ch_with_reference_schedule(ch, monkeypatch):
    """Chapter 5 with exercise 5.3 answered by reference code, so 5.4 is graded on its own."""
    monkeypatch.setattr(ch, "action_at", lambda t, chunks, execute_steps: chunks[t // execute_steps][t % execute_steps])
    return ch


def _echo_policy(window):
    """Chunk whose action k is (newest observation in the window, k): the test can see what ran when."""
    return np.array([[window[-1], k] for k in range(8)], dtype=float)


@pytest.mark.ex5_4
@pytest.mark.points(2)
def test_rollout_pads_the_history_and_replans_on_schedule(ch_with_reference_schedule):
    ch = ch_with_reference_schedule
    world = _Counter()
    trial = ch.rollout(_echo_policy, world.reset, world.step, history=4, execute_steps=3, max_steps=10)
    assert trial["success"] is False and trial["steps"] == 10 and len(trial["actions"]) == 10
    assert [list(w) for w in trial["windows"]] == [[0, 0, 0, 0], [0, 1, 2, 3], [3, 4, 5, 6], [6, 7, 8, 9]]
    sent = np.array([a for a in world.sent])
    # step t runs action t % 3 of the chunk asked for at step 3 * (t // 3)
    assert sent.tolist() == [[3 * (t // 3), t % 3] for t in range(10)]
    assert np.array_equal(np.array(trial["actions"]), sent)
    short = ch.rollout(_echo_policy, world.reset, world.step, history=16, execute_steps=8, max_steps=9)
    # at step 8 nine observations exist (0..8): seven copies of the first pad the front
    assert [list(w) for w in short["windows"]] == [[0] * 16, [0] * 7 + list(range(9))]


@pytest.mark.ex5_4
@pytest.mark.points(1)
def test_rollout_stops_at_success_and_the_time_limit(ch_with_reference_schedule):
    ch = ch_with_reference_schedule
    world = _Counter(goal=5)
    trial = ch.rollout(_echo_policy, world.reset, world.step, history=2, execute_steps=4, max_steps=50)
    assert trial["success"] is True and trial["steps"] == 5 and len(world.sent) == 5
    assert len(trial["windows"]) == 2  # asked at steps 0 and 4, not again after the success
    late = ch.rollout(_echo_policy, world.reset, world.step, history=2, execute_steps=4, max_steps=4)
    assert late["success"] is False and late["steps"] == 4
    calls, world = [], _Counter()
    ch.rollout(lambda w: calls.append(list(w)) or _echo_policy(w), world.reset, world.step, 3, 1, 3)
    assert calls == [[0, 0, 0], [0, 0, 1], [0, 1, 2]]  # execute_steps 1: a new chunk every step


@pytest.mark.ex5_5
@pytest.mark.points(3)
def test_aggregate_is_mean_over_objects(ch):
    episodes = _episodes({"a": [1, 1, 1, 1], "b": [0, 0, 0, 0, 1, 1, 1, 1], "c": [0, 0]})
    per_object, mean = ch.aggregate_results(episodes)
    assert per_object == pytest.approx({"a": 100.0, "b": 50.0, "c": 0.0})
    assert mean == pytest.approx(50.0)  # mean of rates, not 8/14
    with pytest.raises(ValueError):
        ch.aggregate_results([])


@pytest.mark.ex5_6
@pytest.mark.points(3)
def test_paired_difference(ch):
    a = _episodes({"x": [1, 1, 0, 1], "y": [1, 0]})
    b = _episodes({"x": [1, 0, 0, 0], "y": [0, 1], "z": [1]})  # z has no partner: ignored
    diff, a_only, b_only = ch.paired_difference(a, b)
    assert (a_only, b_only) == (3, 1)
    assert diff == pytest.approx(100 * 2 / 6)
    diff_ba, *_ = ch.paired_difference(b, a)
    assert diff_ba == pytest.approx(-diff)
    with pytest.raises(ValueError):
        ch.paired_difference(a, _episodes({"q": [1]}))
