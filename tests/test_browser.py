"""The meshcat page in a real browser (issue 10): headless Chromium opens `scene.html`, the toys are drawn
(not a blank canvas) and the console shows no error. Chromium is Debian's `chromium` package, which
`scripts/setup_system.sh` installs; without it these tests fail and say how to get it."""

from __future__ import annotations

import io

import pytest

from headless_browser import find_browser, open_page


def toy_pixels(png: bytes) -> int:
    """Pixels of a red, yellow or green toy: warm or green, far from the viewer's blue sky and grid."""
    import imageio.v2 as imageio

    rgb = imageio.imread(io.BytesIO(png))[..., :3].astype(int)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return int(((r > b + 60) | ((g > b + 40) & (g > r + 40))).sum())


@pytest.fixture(scope="module")
def browser():
    if find_browser() is None:
        pytest.fail("no Chromium: run `make install` as root (scripts/setup_system.sh installs Debian's chromium) "
                    "or set LEGO_CHROMIUM to a Chrome/Chromium executable")
    return find_browser()


def test_scene_page_draws_the_toys_without_console_errors(browser, tmp_path):
    from lego_min.toys import paper_toy_set
    from lego_min.toys.pictures import scene_html

    toys = [t for t in paper_toy_set() if t.color != "blue"][:6]  # blue toys would hide in the blue sky
    page = scene_html(toys, tmp_path / "scene.html")
    report = open_page(page)
    assert report.errors == [], report.errors
    assert toy_pixels(report.png) > 500, "the page shows no toys (a blank or failed canvas)"


def test_the_check_catches_a_blank_canvas_and_a_console_error(browser, tmp_path):
    blank = tmp_path / "blank.html"
    blank.write_text("<html><body style='margin:0;background:#4080c0'><canvas width=800 height=600></canvas></body></html>")
    assert toy_pixels(open_page(blank, settle_s=0.2).png) == 0
    broken = tmp_path / "broken.html"
    broken.write_text("<html><body><script>console.error('no toys'); drawToys();</script></body></html>")
    errors = open_page(broken, settle_s=0.2).errors
    assert len(errors) == 2 and "no toys" in errors[0] and "drawToys is not defined" in errors[1]
