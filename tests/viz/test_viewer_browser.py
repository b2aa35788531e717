"""The viewer in a real browser: headless Chromium loads the page of the sphere demo's guided
chunk; its screenshot shows the robot (its sphere colour) and the map (the box's colour),
and moving the sliders (from the server, through viser's GUI handles) changes the pixels.
The committed LIBERO episode: the robot and the voxel map drawn, the control step moving them.
Also the static export: one self-contained HTML file that Chromium draws without a server."""

from __future__ import annotations

import numpy as np
import pytest


pytest.importorskip("viser", reason="the viewer needs the viz extra: pip install -e '.[viz]'")
pytest.importorskip("pybullet", reason="the sphere demo's episodes need pybullet (the benchmarks extra)")
from nudge.viz.browser import Browser, chromium, free_port, hue_pixels, settled  # noqa: E402

if chromium() is None:
    pytest.skip("headless Chromium is not installed: run scripts/install_chromium.sh", allow_module_level=True)

from pathlib import Path  # noqa: E402

from nudge.viz.viewer import CLEAR, MAP, WORLD, export_html, view  # noqa: E402

LIBERO_TRACE = Path(__file__).resolve().parents[2] / "benchmarks/results/libero/traces/task0_init0_one_nudge.npz"

MIN_PIXELS = 200  # of the robot's and the box's colours in a 1000 x 610 screenshot (the box: about 400)


@pytest.fixture(scope="module")
def demo_trace():
    import torch

    from nudge.bench.sphere.trace import demo_trace

    torch.set_num_threads(1)
    return demo_trace()


def _drawn(img: np.ndarray) -> bool:
    return hue_pixels(img, CLEAR) > MIN_PIXELS and hue_pixels(img, WORLD) > MIN_PIXELS


@pytest.mark.slow
def test_page_draws_robot_and_map_and_sliders_redraw(demo_trace, tmp_path):
    viewer = view(demo_trace, port=free_port(), block=False)
    try:
        with Browser(viewer.url) as browser:
            before = settled(browser, _drawn)
            robot, box = hue_pixels(before, CLEAR), hue_pixels(before, WORLD)
            assert robot > MIN_PIXELS, f"robot sphere colour {CLEAR} on {robot} pixels"
            assert box > MIN_PIXELS, f"box colour {WORLD} on {box} pixels"
            viewer.sliders["chunk step"].value = 0
            viewer.sliders["denoising step"].value = 1
            after = settled(browser, lambda img: not np.array_equal(img, before))
            changed = int((np.abs(after.astype(int) - before.astype(int)).max(-1) > 30).sum())
            assert changed > 1000, f"moving the sliders changed {changed} pixels"
            assert hue_pixels(after, CLEAR) > MIN_PIXELS  # the robot is still drawn, elsewhere
    finally:
        viewer.close()


@pytest.mark.slow
def test_a_libero_episode_draws_robot_and_voxel_map_and_the_control_step_moves_them():
    viewer = view(LIBERO_TRACE, port=free_port(), block=False)
    try:
        with Browser(viewer.url) as browser:
            def drawn(img):
                return hue_pixels(img, CLEAR) > MIN_PIXELS and hue_pixels(img, MAP) > MIN_PIXELS

            before = settled(browser, drawn)
            assert hue_pixels(before, CLEAR) > MIN_PIXELS and hue_pixels(before, MAP) > MIN_PIXELS
            viewer.set("control step", 100)
            after = settled(browser, lambda img: not np.array_equal(img, before))
            changed = int((np.abs(after.astype(int) - before.astype(int)).max(-1) > 30).sum())
            assert changed > 1000, f"moving the control step changed {changed} pixels"
    finally:
        viewer.close()


@pytest.mark.slow
def test_static_export_draws_without_a_server(demo_trace, tmp_path):
    page = export_html(demo_trace, tmp_path / "scene.html", sliders={"unguided chunk": False})
    assert page.stat().st_size > 100_000 and "__VISER_EMBED_DATA__" in page.read_text()
    with Browser(page.as_uri()) as browser:
        img = settled(browser, _drawn)
    assert hue_pixels(img, CLEAR) > MIN_PIXELS and hue_pixels(img, WORLD) > MIN_PIXELS
