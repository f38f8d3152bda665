"""Chapter 6 runs as a script: it reads the committed studies and the ladder's demo-count rungs, and draws its plots."""

from pathlib import Path

from _chapter_run import run_chapter_script


def test_chapter06_reads_the_committed_studies_and_draws_the_plots(tmp_path):
    out = run_chapter_script("06_scaling.py", tmp_path, timeout=300).stdout
    assert "the small one inside the large: True" in out
    assert "| DetPool | 243 | 250 | 8/48 (16.7 %) |" in out  # the ladder's half-data rung
    assert "DetPool, twice the demos (250 -> 500): +16.7 points, 95 % CI +2.1 to +33.3" in out
    assert "the paper's DetPool curve: s(n) = 89.8" in out
    assert "Spearman rho of distance and success over 16 objects: -0.27" in out  # the committed similarity study
    assert "| light40 | 5/64 | -14.1 (-26.6 to -1.6) | 2/48 | -25.0 (-39.6 to -10.4) | 55.0 |" in out  # and robustness
    # the committed training studies, each cell paired with its study's first cell
    assert "| tall-d250 | 242 | 250 | 7/48 (15 %) | -12.5 (-29.2 to +4.2) | 7/64 (11 %) |" in out
    assert "| delta-d500 | 242 | 500 | 14/48 (29 %) | +2.1 (-12.5 to +16.7) | 12/64 (19 %) |" in out
    assert "| mean-d500 | 242 | 500 | 5/48 (10 %) | -16.7 (-31.2 to -4.2) | 10/64 (16 %) |" in out
    assert "| red-d500 | 242 | 500 | 5/48 (10 %) | -16.7 (-31.2 to -2.1) | 9/64 (14 %) |" in out
    assert "| no-ring-d200 | 135 | 200 | 16/48 (33 %) | +20.8 (+6.2 to +35.4) | 21/64 (33 %) |" in out
    assert "| c16-k8-d500 | 243 | 500 | 11/48 (23 %) | -4.2 (-16.7 to +6.2) | 16/64 (25 %) |" in out  # c-k's 5 cells
    assert "| small-d500 | 243 | 500 | 16/48 (33 %) | +6.2 (-10.4 to +22.9) | 12/64 (19 %) |" in out  # policy size's 3
    assert "not run yet" not in out  # every study of the chapter has its cells
    assert "colour/red-d500, validation toys by colour: blue 0/9, green 0/11, red 2/12, yellow 3/16" in out
    for png in ("demo_scaling.png", "similarity.png"):
        assert (Path(tmp_path) / "ch06" / png).stat().st_size > 10_000
