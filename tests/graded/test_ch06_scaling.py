"""Graded tests for chapter 6: the tools of a scaling study (subsets, shape distance, rank correlation, curve, paired bootstrap)."""

import numpy as np
import pytest


@pytest.fixture(scope="module")
def ch(load_chapter):
    return load_chapter(6)


def _records(n_toys=6, demos=(0, 1, 2, 3)):
    # demo indices out of order and with a gap, as a collection with failed attempts leaves them
    return [{"toy_id": f"toy_{t:03d}", "demo_index": d, "episode_id": 10 * t + d} for t in range(n_toys) for d in demos[::-1]]


@pytest.mark.ex6_1
@pytest.mark.points(2)
def test_nested_subsets_nest_in_both_counts_and_keep_the_first_demos(ch):
    records = _records(demos=(0, 2, 5, 7))
    for n_toys in range(1, 6):
        for k in range(1, 4):
            small = ch.nested_subset(records, n_toys, k, seed=3)
            assert len(small) == n_toys * k and len({r["toy_id"] for r in small}) == n_toys
            ids = {r["episode_id"] for r in small}
            assert ids <= {r["episode_id"] for r in ch.nested_subset(records, n_toys + 1, k, seed=3)}
            assert ids <= {r["episode_id"] for r in ch.nested_subset(records, n_toys, k + 1, seed=3)}
    one = ch.nested_subset(records, 6, 1)
    assert sorted(r["demo_index"] for r in one) == [0] * 6  # the first demo of each toy by demo_index
    assert sorted({r["demo_index"] for r in ch.nested_subset(records, 6, 2)}) == [0, 2]
    kept = ch.nested_subset(records, 6, 3)
    assert kept == [r for r in records if r in kept]  # the records' own order


@pytest.mark.ex6_1
@pytest.mark.points(1)
def test_the_toy_order_comes_from_the_seed_and_bad_counts_are_refused(ch):
    records = _records(n_toys=20)
    chosen = lambda seed: sorted({r["toy_id"] for r in ch.nested_subset(records, 5, 1, seed=seed)})
    toys = sorted({r["toy_id"] for r in records})
    assert chosen(1) == sorted(toys[i] for i in np.random.default_rng(1).permutation(20)[:5])
    assert chosen(1) == chosen(1) and chosen(1) != chosen(2)
    assert chosen(0) != toys[:5]  # not simply the first toys by name
    for n_toys, k in ((21, 1), (0, 1), (3, 0)):
        with pytest.raises(ValueError):
            ch.nested_subset(records, n_toys, k)


@pytest.mark.ex6_2
@pytest.mark.points(2)
def test_chamfer_distance_hand_values(ch):
    a = np.array([[0.0, 0, 0], [1, 0, 0]])
    b = np.array([[0.0, 0, 0], [3, 0, 0]])
    # a -> b: 0 and 1 (mean 0.5); b -> a: 0 and 2 (mean 1.0); the average of the two directions
    assert ch.chamfer_distance(a, b) == pytest.approx(0.75)
    assert ch.chamfer_distance(b, a) == pytest.approx(0.75)
    assert ch.chamfer_distance(a, a) == 0.0
    inside = np.array([[0.0, 0, 0]])
    assert ch.chamfer_distance(inside, b) == pytest.approx(0.5 * (0.0 + 1.5))  # one direction alone would say 0


@pytest.mark.ex6_2
@pytest.mark.points(1)
def test_chamfer_distance_matches_the_librarys_on_random_clouds(ch):
    from lego_min.studies.similarity import chamfer

    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(200, 3)), rng.normal(size=(150, 3)) + [0.3, 0, 0]
    assert ch.chamfer_distance(a, b) == pytest.approx(chamfer(a, b), rel=1e-9)
    assert ch.chamfer_distance(a, b + [1.0, 0, 0]) > ch.chamfer_distance(a, b)


@pytest.mark.ex6_3
@pytest.mark.points(2)
def test_spearman_with_ties_matches_scipy(ch):
    from scipy.stats import spearmanr

    assert ch.spearman_rho([1, 2, 3, 4], [10, 20, 20, 40]) == pytest.approx(0.9486833, abs=1e-6)
    assert ch.spearman_rho([1, 2, 3], [3, 2, 1]) == pytest.approx(-1.0)
    assert ch.spearman_rho([1, 2, 3, 4], [1, 4, 9, 16]) == pytest.approx(1.0)  # monotone, not linear
    rng = np.random.default_rng(1)
    for _ in range(5):
        x = rng.integers(0, 5, size=16).astype(float)  # many ties, like success counts out of 16
        y = x + rng.integers(0, 4, size=16)
        assert ch.spearman_rho(x, y) == pytest.approx(spearmanr(x, y)[0], abs=1e-9)


@pytest.mark.ex6_3
@pytest.mark.points(1)
def test_spearman_refuses_unpaired_or_too_short_input(ch):
    with pytest.raises(ValueError):
        ch.spearman_rho([1, 2, 3], [1, 2])
    with pytest.raises(ValueError):
        ch.spearman_rho([1], [1])


@pytest.mark.ex6_4
@pytest.mark.points(2)
def test_the_fit_recovers_a_curve_it_was_made_from(ch):
    n = np.array([100, 250, 500, 1000, 2500, 10000])
    s = 90.0 - 300.0 * n**-0.5
    s_inf, b, alpha = ch.fit_saturating_curve(n, s)
    assert (s_inf, b, alpha) == pytest.approx((90.0, 300.0, 0.5), rel=1e-6)
    s_inf, b, alpha = ch.fit_saturating_curve(n, 70.0 - 50.0 * n**-0.25, alphas=np.array([0.1, 0.25, 0.5]))
    assert (s_inf, b, alpha) == pytest.approx((70.0, 50.0, 0.25), rel=1e-6)


@pytest.mark.ex6_4
@pytest.mark.points(1)
def test_the_fit_of_the_papers_column_is_the_least_squares_one(ch):
    from lego_min.paper import PAPER_DEMOS, PAPER_SIM_TABLE

    n, s = np.array(PAPER_DEMOS, float), np.array(PAPER_SIM_TABLE["detpool"])
    s_inf, b, alpha = ch.fit_saturating_curve(n, s)
    error = ((s_inf - b * n**-alpha - s) ** 2).sum()
    assert error < 15.0 and 80.0 < s_inf < 100.0  # an RMS residual of about 1.3 points
    for other in (alpha - 0.1, alpha + 0.1):  # no other alpha on the grid does better
        x = n**-other
        coef, *_ = np.linalg.lstsq(np.stack([np.ones_like(x), -x], axis=1), s, rcond=None)
        assert ((coef[0] - coef[1] * x - s) ** 2).sum() >= error - 1e-9
    with pytest.raises(ValueError):
        ch.fit_saturating_curve([250, 500], [56.6, 68.2])


@pytest.mark.ex6_5
@pytest.mark.points(2)
def test_paired_bootstrap_pairs_by_trial(ch):
    a = {f"t{i}": i < 30 for i in range(48)}
    b = {f"t{i}": i < 24 for i in range(48)}
    diff, low, high = ch.paired_bootstrap(a, b, n_resamples=4000, seed=0)
    assert diff == pytest.approx(12.5)
    # 6 of 48 trials differ, all one way: the interval stays above zero and near the binomial one
    assert 0.0 < low < diff < high < 25.0
    assert ch.paired_bootstrap(a, a) == (0.0, 0.0, 0.0)
    # only the shared trials count
    assert ch.paired_bootstrap({**a, "extra": True}, b, n_resamples=4000, seed=0) == (diff, low, high)
    assert ch.paired_bootstrap(a, b, n_resamples=4000, seed=0) == (diff, low, high)  # the seed fixes it


@pytest.mark.ex6_5
@pytest.mark.points(1)
def test_paired_bootstrap_is_tighter_than_unpaired_and_refuses_disjoint_cells(ch):
    # the same 48 hard/easy trials for both cells plus 4 gained: pairing cancels the shared difficulty
    a = {i: i % 2 == 0 or i in (1, 3, 5, 7) for i in range(48)}
    b = {i: i % 2 == 0 for i in range(48)}
    diff, low, high = ch.paired_bootstrap(a, b, n_resamples=4000)
    assert diff == pytest.approx(100 * 4 / 48)
    assert high - low < 20.0 and low >= 0.0  # unpaired intervals of 28 and 24 of 48 would span about 40 points
    with pytest.raises(ValueError):
        ch.paired_bootstrap({"x": True}, {"y": False})
