import math

import numpy as np
import pytest
import torch

from c3dm import context as ctx
from c3dm.frames import ActionSpace, ImageFrame, action_xy_to_grid
from c3dm.synthetic import action_space, image_frame, make_demos


def _ravens_like():
    space = ActionSpace((0.25, -0.25, 0.0, -math.pi / 4, -0.1, -0.1) * 2,
                        (0.75, 0.25, 0.2, math.pi / 4, 0.1, 0.1) * 2,
                        (False, False, False, True, False, False) * 2)
    frame = ImageFrame.top_down((0.25, 0.75), (-0.25, 0.25), 64)
    return space, frame


def test_action_normalise_round_trip_and_constant_dims():
    space = action_space()
    rng = np.random.default_rng(0)
    a = space.denormalize(rng.uniform(-1, 1, (100, 12)))
    assert np.allclose(space.denormalize(space.normalize(a)), a, atol=1e-12)
    assert np.all(space.normalize(a)[:, [2, 4, 5]] == 0)


def test_periodic_error_and_wrap():
    space = action_space()
    a, b = np.zeros(12), np.zeros(12)
    a[3], b[3] = math.pi - 0.1, -math.pi + 0.1
    assert space.error(a, b)[3] == pytest.approx(-0.2)
    w = space.wrap(np.full(12, 0.0) + np.eye(12)[3] * (math.pi + 0.5))
    assert w[3] == pytest.approx(-math.pi + 0.5)


@pytest.mark.parametrize("maker", [lambda: (action_space(), image_frame(64)), _ravens_like])
def test_world_pixel_grid_round_trip(maker):
    space, frame = maker()
    rng = np.random.default_rng(1)
    xy = space.denormalize(rng.uniform(-1, 1, (200, 12)))[:, :2]
    for hr in (False, True):
        uv = frame.world_to_pixel(xy, hr)
        assert np.allclose(frame.pixel_to_world(uv, hr), xy, atol=1e-9)
        assert np.allclose(frame.grid_to_pixel(frame.pixel_to_grid(uv, hr), hr), uv, atol=1e-9)
    # top-down convention: columns grow with +x, rows with -y; the workspace spans the image
    lo = frame.world_to_pixel(np.array([space.low[0], space.high[1]]))
    hi = frame.world_to_pixel(np.array([space.high[0], space.low[1]]))
    assert np.allclose(lo, [0, 0]) and np.allclose(hi, [frame.size, frame.size])


@pytest.mark.parametrize("maker", [lambda: (action_space(), image_frame(64)), _ravens_like])
def test_action_to_grid_matches_frame(maker):
    space, frame = maker()
    rng = np.random.default_rng(2)
    a = space.denormalize(rng.uniform(-1, 1, (50, 12)))
    g = action_xy_to_grid(space, frame, 1)
    an = space.normalize(a)[:, 6:8]
    via_matrix = an @ g[:2, :2].T + g[:2, 2]
    via_frame = frame.pixel_to_grid(frame.world_to_pixel(a[:, 6:8]))
    assert np.allclose(via_matrix, via_frame, atol=1e-9)


@pytest.mark.parametrize("maker", [lambda: (action_space(), image_frame(64)), _ravens_like])
def test_global_window_round_trip(maker):
    space, frame = maker()
    g = torch.as_tensor(action_xy_to_grid(space, frame, 0), dtype=torch.float64)
    gen = torch.Generator().manual_seed(3)
    xy = torch.rand(500, 2, generator=gen, dtype=torch.float64) * 2 - 1
    half = torch.rand(500, generator=gen, dtype=torch.float64) * 0.8 + 0.2
    c = (torch.rand(500, 2, generator=gen, dtype=torch.float64) * 2 - 1) * (1 - half[:, None])
    win = ctx.xy_global_to_window(xy, g, c, half)
    assert torch.allclose(ctx.xy_window_to_global(win, g, c, half), xy, atol=1e-6)
    # the window's centre is the window frame's origin; its edges are at +-1 in grid terms
    centre_xy = ctx.affine(torch.linalg.inv(g)[None], c)
    assert torch.allclose(ctx.xy_global_to_window(centre_xy, g, c, half),
                          torch.zeros(500, 2, dtype=torch.float64), atol=1e-9)
    px = ctx.grid_to_pixel(ctx.affine(g[None], xy), frame.size)
    assert torch.allclose(ctx.affine(torch.linalg.inv(g)[None],
                                     ctx.pixel_to_grid(px, frame.size)), xy, atol=1e-6)


def test_window_schedules():
    t = torch.linspace(0, 1, 11)
    z = ctx.zoom_half(t, 0.2)
    assert z[0] == pytest.approx(0.2) and z[-1] == pytest.approx(1.0)
    assert torch.all(z[1:] > z[:-1])
    m = ctx.mask_half(t, 0.25)
    assert m[0] == pytest.approx(0.25) and m[-1] == pytest.approx(1.0)
    assert torch.all(m >= 0.25)


@pytest.mark.parametrize("ratio", [0.2, 0.4])
def test_jitter_keeps_fixation_inside_window(ratio):
    gen = torch.Generator().manual_seed(4)
    n = 20_000
    p = torch.rand(n, 2, generator=gen) * 2 - 1
    t = torch.rand(n, generator=gen)
    half = ctx.zoom_half(t, ratio)
    offset = ctx.jitter(t, half, 0.1, 0.5, gen)
    c = ctx.window_centre(p, half, offset)
    assert torch.all((p - c).abs() <= half[:, None] + 1e-6)
    # the window stays inside the image and jitter really moves it
    assert torch.all(c.abs() <= 1 - half[:, None] + 1e-6)
    assert float(offset.abs().max()) > 0.1
    # jitter is within (j0 + j1 t) of the half window
    assert torch.all(offset.abs() <= ((0.1 + 0.5 * t) * half)[:, None] + 1e-6)


def _dot_image(frame, xy_world, value=1.0):
    """A high-res float image (1, 1, Hh, Wh) with a 3x3 bright square at a world point."""
    img = torch.zeros(1, 1, frame.hr_size, frame.hr_size)
    u, v = frame.world_to_pixel(np.asarray(xy_world), hr=True)
    img[0, 0, int(v) - 1:int(v) + 2, int(u) - 1:int(u) + 2] = value
    return img


def test_zoom_puts_fixation_at_window_centre_and_fills_background():
    space, frame = action_space(), image_frame(32)
    g = torch.as_tensor(action_xy_to_grid(space, frame, 0), dtype=torch.float32)
    xy = np.array([0.31, -0.47])
    img = _dot_image(frame, xy)
    p = ctx.affine(g[None], torch.as_tensor(xy, dtype=torch.float32)[None])
    half = torch.tensor([0.2])
    out = ctx.sample_window(img, torch.tensor([[0.5]]), p, half, 32, supersample=2)
    peak = np.unravel_index(int(out[0, 0].argmax()), (32, 32))
    assert abs(peak[0] + 0.5 - 16) <= 1.5 and abs(peak[1] + 0.5 - 16) <= 1.5
    # a window hanging off the image is filled with the background value
    off = ctx.sample_window(img, torch.tensor([[0.5]]), torch.tensor([[1.0, 1.0]]), half, 32)
    assert float(off[0, 0, -1, -1]) == pytest.approx(0.5, abs=1e-5)


def test_mask_keeps_window_and_sets_background():
    img = torch.rand(2, 3, 16, 16)
    bg = torch.tensor([[9.0, 9.0, 9.0], [7.0, 7.0, 7.0]])
    centres = torch.tensor([[0.0, 0.0], [-0.5, 0.5]])
    out = ctx.apply_mask(img, bg, centres, torch.tensor([0.5, 0.25]))
    assert torch.equal(out[0, :, 4:12, 4:12], img[0, :, 4:12, 4:12])
    assert torch.all(out[0, :, :4] == 9) and torch.all(out[0, :, :, 12:] == 9)
    assert torch.equal(out[1, :, 10:14, 2:6], img[1, :, 10:14, 2:6])
    assert int((out[1] != 7).sum()) == 3 * 16


def test_rotation_augmentation_moves_image_and_action_together():
    from c3dm.policies import make_policy

    demos = make_demos(range(6), size=32)
    policy = make_policy("c3dm", demos.space, demos.frame, 3,
                         {"encoder_width": 8, "hidden": 32, "embed": 32})
    from c3dm.policies.images import DemoTensors

    batch = DemoTensors(demos).batch(torch.arange(6))
    gen = torch.Generator().manual_seed(5)
    rot, act = policy.augment(batch["action"], gen)
    assert rot is not None and not torch.allclose(act, batch["action"])
    red = torch.tensor([215, 35, 35]) / 255.0
    for k in range(6):
        # the red T is where the rotated pick action says it is, in the rotated image
        p = ctx.affine(policy.g_from_a[0][None], act[k:k + 1, :2])
        win = ctx.sample_window(batch["image_hr"][k:k + 1], batch["background"][k:k + 1], p,
                                torch.tensor([0.06]), 8, rot[k:k + 1], 1)
        dist = (win[0] - red[:, None, None]).abs().sum(0)
        assert float(dist[2:6, 2:6].min()) < 0.25
        # yaw turned by the image's rotation; rows grow with -y, so a counter-clockwise turn
        # of the world is a clockwise turn in grid coordinates
        theta_grid = math.atan2(float(rot[k, 1, 0]), float(rot[k, 0, 0]))
        d_yaw = float(act[k, 3] - batch["action"][k, 3]) * math.pi
        assert math.remainder(d_yaw + theta_grid, 2 * math.pi) == pytest.approx(0, abs=1e-4)


def test_the_tolerance_table_in_tasks_md_is_what_the_catalogue_and_frames_give():
    """docs/tasks.md's pixels-per-tolerance table, recomputed: last zoom window (0.2) and the
    whole image, at the default 64 px and 4x over the 0.5 m workspace."""
    import re
    from pathlib import Path

    from c3dm.vocab import TASKS

    frame = ImageFrame.top_down((0.25, 0.75), (-0.25, 0.25), 64, 4)
    assert frame.metres_per_px(1.0) == pytest.approx(0.5 / 64)
    assert frame.metres_per_px(0.2) == pytest.approx(0.5 / 256)  # the source limits it
    assert ImageFrame.top_down((0.25, 0.75), (-0.25, 0.25), 64, 16).metres_per_px(0.2) == \
        pytest.approx(0.1 / 64)  # the window's pixels limit it
    doc = (Path(__file__).resolve().parents[2] / "docs" / "tasks.md").read_text()
    rows = re.findall(r"^\| `([a-z-]+)` \| ([a-z]+|-) \| ([\d.]+) / ([\d.]+) mm \| \**([\d.]+)\** "
                      r"/ ([\d.]+) \| ([\d.]+) / ([\d.]+) \|$", doc, re.M)
    want_rows = {(t, f.name) for t, info in TASKS.items() for f in info.forms}
    want_rows |= {(t, "-") for t, info in TASKS.items() if info.tolerance_m and not info.forms}
    assert {r[:2] for r in rows} == want_rows and len(rows) == len(want_rows)
    for task, form, ours, paper, *px in rows:
        info = TASKS[task]
        tol = info.tolerance(None if form == "-" else form)
        assert float(ours) == pytest.approx(1000 * tol)
        assert float(paper) == pytest.approx(1000 * info.paper_tolerance_m)
        want = [t / frame.metres_per_px(w) for w in (0.2, 1.0)
                for t in (tol, info.paper_tolerance_m)]
        assert [float(x) for x in px] == pytest.approx(want, abs=0.05)
        if form in ("paper", "-"):  # issue 16: the zoom resolves every paper tolerance
            assert want[0] >= 2.0, (task, form)
