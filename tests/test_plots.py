"""The notebook figures: the compass projects like the renderer, titles never overlap, every waypoint line shows."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from pivot_r.core import primitives as prims
from pivot_r.dataset import waypoints as wp  # noqa: E402
from pivot_r.viz import plots  # noqa: E402


@pytest.fixture(scope="module")
def env112():
    from pivot_r.sim.env import MiniWaveEnv

    e = MiniWaveEnv(image_size=112)
    e.reset(seed=0, options={"skill": "pick", "level": 2})
    yield e
    e.close()


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def _demo():
    """A hand-made move_near-like demo: 3 primitives, a pause with the fingers closing inside the second."""
    plan = [prims.Primitive("close to", "cola can"), prims.Primitive("grasp", "cola can"),
            prims.Primitive("move up", "cola can")]
    primitive = np.array([0] * 10 + [1] * 6 + [2] * 8)
    T = len(primitive)
    state = np.zeros((T + 1, 7))
    state[:11, 0] = np.linspace(0, 0.2, 11)     # moving until frame 10, then at rest
    state[11:, 0] = 0.2
    state[:, 6] = 1.0
    state[13:17, 6] = np.linspace(1.0, 0.4, 4)  # the fingers close over frames 13..16
    state[17:, 6] = 0.4
    state[17:, 2] = np.linspace(0, 0.1, T + 1 - 17)
    return plan, primitive, state


def _overlaps(fig, texts) -> list[tuple[str, str]]:
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    boxes = [(t.get_text(), t.get_window_extent(renderer)) for t in texts if t.get_text()]
    return [(a, b) for i, (a, ba) in enumerate(boxes) for b, bb in boxes[i + 1:] if ba.overlaps(bb)]


def test_projection_matches_the_renderer(env112):
    """Projected object centres land on the objects' pixels in a segmentation render."""
    from pivot_r.sim.segmentation import Segmenter, object_geoms

    seg = Segmenter(env112)
    try:
        ids = seg.geom_ids()
        for name in env112.task.object_names:
            v, u = np.nonzero(np.isin(ids, object_geoms(env112, name)))
            centre = plots.project(env112, [env112.object_pose(name)[0]])[0]
            assert np.hypot(centre[0] - u.mean(), centre[1] - v.mean()) < 3, name
    finally:
        seg.close()
    p = plots.table_point(env112, 30.0, 80.0)
    assert p[2] == pytest.approx(0.0)
    np.testing.assert_allclose(plots.project(env112, [p])[0], [30.0, 80.0], atol=1e-6)


def test_compass_shows_the_rolled_frame(env112):
    """Policy image: far (+x) points up and the robot's left (+y) points left, as scene.py promises."""
    fig, ax = plt.subplots()
    ax.imshow(np.zeros((112, 112, 3), np.uint8))
    origin, far, left = plots.camera_compass(ax, env112)
    (du, dv), (lu, lv) = far - origin, left - origin
    assert dv < 0 and abs(dv) > 2 * abs(du)
    assert lu < 0 and abs(lu) > 2 * abs(lv)
    assert ax.get_xlim() == (-0.5, 111.5)
    texts = [t.get_text() for t in ax.texts if t.get_text()]  # the arrows are empty annotations
    assert texts == ["far +x", "left +y"]


def test_compass_works_before_the_first_reset():
    from pivot_r.sim.env import MiniWaveEnv

    fresh = MiniWaveEnv(image_size=64)
    try:
        before = plots._camera(fresh, "policy")
        fresh.reset(seed=0)
        after = plots._camera(fresh, "policy")
        cam = fresh.model.camera("policy").id
        np.testing.assert_allclose(before[0], fresh.data.cam_xpos[cam])
        np.testing.assert_allclose(before[1], fresh.data.cam_xmat[cam].reshape(3, 3), atol=1e-6)
        np.testing.assert_allclose(before[1], after[1])
    finally:
        fresh.close()


def test_image_grid_titles_do_not_overlap(env112):
    long = "Could you please knock over the tall yellow tube standing to the left of the red can?"
    images = [np.zeros((112, 112, 3), np.uint8)] * 6
    fig = plots.image_grid(images, [f"{i}: {long}" for i in range(6)], cols=3, size=2.2, compass=env112)
    axes = [ax for ax in fig.axes if ax.images]
    assert not _overlaps(fig, [ax.title for ax in axes])
    renderer = fig.canvas.get_renderer()
    for ax in axes:  # a title stays above its own image, clear of the row above
        assert ax.title.get_window_extent(renderer).y0 >= ax.get_window_extent(renderer).y1 - 1


def test_waypoint_frames_are_titled_with_what_happens_there():
    plan, primitive, state = _demo()
    kinds = plots.waypoint_kinds(primitive, state, plan)
    assert kinds[10] == "close to the cola can"
    assert kinds[16] == "grasp the cola can"
    assert kinds[24] == "move up the cola can + end"
    rsc = set(wp.rsc_frames(state).tolist()) - set(wp.pac_frames(primitive).tolist())
    assert rsc and {kinds[k] for k in rsc} <= {"rest", "gripper"}
    assert kinds[5].startswith("in close to")
    fig = plots.waypoint_frames_figure(np.zeros((len(state), 32, 32, 3), np.uint8), primitive, state, plan)
    titled = [ax.title for ax in fig.axes if ax.images]
    assert titled and all(":" in t.get_text() for t in titled)
    assert not _overlaps(fig, titled)


def test_every_staircase_line_is_visible():
    """One panel per policy, so pac+rsc cannot hide under pac; the frames RSC adds are marked."""
    plan, primitive, state = _demo()
    fig = plots.waypoint_policies(primitive, state)
    panels = {ax.get_title().split(":")[0]: ax for ax in fig.axes if ax.get_title()}
    assert set(panels) == set(wp.POLICIES)
    labels = [line.get_label() for line in panels["pac+rsc"].get_lines()]
    assert "pac+rsc" in labels and "added by rsc" in labels
    assert not _overlaps(fig, [ax.title for ax in fig.axes])


def test_primitive_timelines_label_every_row():
    plan, primitive, _ = _demo()
    fig, ax = plots.primitive_timelines([("expert", primitive, plan), ("info", primitive, plan)])
    assert [t.get_text() for t in ax.get_yticklabels()] == ["expert", "info"]
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["close to", "grasp", "move up"]


def test_waypoint_frames_are_framed_by_kind_and_can_zoom_on_the_hand(env112):
    """Each thumbnail's border says PAC, RSC, both or neither; with an env the thumbnails are crops around the
    projected grip site, and only the policies asked for get a row."""
    plan, primitive, state = _demo()
    state = state.copy()
    state[:, :3] = env112.state()[:3]  # the grip site where the env's hand is, so it projects into the image
    rgb = np.zeros((len(state), 112, 112, 3), np.uint8)
    pac, rsc = set(wp.pac_frames(primitive).tolist()), set(wp.rsc_frames(state).tolist())
    fig = plots.waypoint_frames_figure(rgb, primitive, state, plan, policies=("pac", "rsc", "pac+rsc"), max_cols=6,
                                       zoom_env=env112, zoom=0.5, title="event waypoints")
    shown = [ax for ax in fig.axes if ax.images]
    assert len(fig.axes) == 3 * 6 and shown
    assert all(ax.images[0].get_array().shape[:2] == (56, 56) for ax in shown)     # half the image's height
    colours = {"PAC": "tab:blue", "RSC": "tab:red", "PAC + RSC": "tab:purple"}
    for ax in shown:
        k = int(ax.get_title().split(":")[0])
        kind = {(True, True): "PAC + RSC", (True, False): "PAC", (False, True): "RSC"}[(k in pac, k in rsc)]
        edge = matplotlib.colors.to_hex(ax.spines["top"].get_edgecolor())
        assert edge == matplotlib.colors.to_hex(colours[kind]), (k, kind)
    assert fig._suptitle.get_text() == "event waypoints"
    assert [t.get_text().split(":")[0] for t in fig.legends[0].get_texts()] == ["PAC", "RSC", "both"]
    whole = plots.waypoint_frames_figure(rgb, primitive, state, plan, policies=("next",))
    assert {ax.images[0].get_array().shape[:2] for ax in whole.axes if ax.images} == {(112, 112)}


def test_crop_stays_inside_the_image():
    image = np.arange(100 * 100 * 3, dtype=np.uint8).reshape(100, 100, 3)
    np.testing.assert_array_equal(plots._crop_around(image, (50, 50), 0.2), image[40:60, 40:60])
    np.testing.assert_array_equal(plots._crop_around(image, (-30, 99), 0.2), image[80:100, 0:20])


def test_segment_boxes_one_box_per_primitive_in_seconds():
    lengths = {"close to": [20, 30, 25], "grasp": [2, 3]}
    fig = plots.segment_boxes(lengths, dt=0.1, title="how long")
    ax = fig.axes[0]
    assert ax.get_title() == "how long" and ax.get_ylabel() == "seconds per segment"
    assert [t.get_text() for t in ax.get_xticklabels()] == ["close to\n(n=3)", "grasp\n(n=2)"]
    medians = [line.get_ydata()[0] for line in ax.lines if line.get_gid() == "median"]
    np.testing.assert_allclose(sorted(medians), [0.25, 2.5])


def test_brightness_curve_axes_read_like_the_legend():
    fig, ax = plt.subplots()
    plots.brightness_curve(ax, np.arange(5) * 0.1, [10, 20, 30, 20, 10], marks=(0, 2), key_light=[0.2, 0.4, 0.6, 0.4, 0.2])
    twin = [a for a in fig.axes if a is not ax][0]
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend == [ax.get_ylabel(), twin.get_ylabel()]
