"""NGDF's and Transporter's own mechanics, with the learned parts replaced by exact ones (the
contract and golden tests cover what every method shares)."""

import numpy as np
import pytest
import torch

from c3dm.frames import LAYOUT
from c3dm.golden import TINY
from c3dm.policies import make_policy
from c3dm.synthetic import make_demos


@pytest.fixture(scope="module")
def demos():
    return make_demos(range(4), size=32)


def test_ngdf_descent_on_the_true_distance_lands_on_the_demonstration(demos):
    """With d_theta the exact pose distance, descent from random starts finds the pose, and
    the place is found given the pick (the periodic yaw wrapped on the way)."""
    policy = make_policy("ngdf", demos.space, demos.frame, 3, {**TINY, "iters": 150})
    policy.set_image_stats(demos)
    target = torch.as_tensor(demos.space.normalize(demos.action), dtype=torch.float32)

    def exact(emb, q, chain, cond):
        return policy.target_distance(q, target[:, None, LAYOUT.pose(chain)], chain)

    policy._field = exact
    action, trace = policy.predict({"image": demos.image, "image_hr": demos.image_hr},
                                   generator=torch.Generator().manual_seed(0))
    _, half = demos.space._centre_half()
    err = demos.space.error(action, demos.action) / half  # normalised, the yaw wrapped
    assert np.abs(err).max() < 0.02, np.abs(err).max(0)
    assert trace["pick_distance"].shape == (4,) and trace["place_distance"].max() < 0.02


def test_ngdf_distance_weights_rotation_by_the_lever_arm(demos):
    policy = make_policy("ngdf", demos.space, demos.frame, 3, {**TINY, "rot_radius": 0.1})
    q0 = torch.zeros(1, 6)
    q = q0.clone()
    q[0, 3] = 0.5  # half the yaw's normalised half-range
    _, half = demos.space._centre_half()
    expected = 0.5 * half[3] * 0.1 / half[0]
    assert float(policy.target_distance(q, q0, 0)) == pytest.approx(expected, rel=1e-5)
    q[0, 3] = 0.999  # the other end of a periodic yaw is near
    q0[0, 3] = -0.999
    assert float(policy.target_distance(q, q0, 0)) < 0.01


@pytest.mark.parametrize("stride", [1, 2])
def test_transporter_place_finds_the_rotated_crop(demos, stride):
    """Query features with an asymmetric mark around the pick, key features with the same mark
    turned by theta_k about the place: the correlation's argmax is (k, the place pixel)."""
    policy = make_policy("transporter", demos.space, demos.frame, 3,
                         {**TINY, "rotations": 8, "features": 1, "stride": stride,
                          "crop": 0.5})
    frame, m = demos.frame, policy.maps_size
    pick_w, place_w = np.array([-0.3, 0.2]), np.array([0.35, -0.3])
    marks = np.array([[0.0, 0.0], [0.15, 0.0], [0.3, 0.0], [0.0, 0.12]])  # an L, world units
    k_true = 3
    theta = float(policy._thetas()[k_true])
    rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])

    def paint(points):
        img = torch.zeros(1, 1, m, m)
        for px in frame.world_to_pixel(points) / stride:
            img[0, 0, int(px[1]), int(px[0])] = 1.0
        return img

    query = paint(pick_w + marks)
    key = paint(place_w + marks @ rot.T)
    pick_pix = torch.as_tensor(frame.world_to_pixel(pick_w)[None].astype(np.int64))
    logits = policy._place_logits(key, query, pick_pix)
    s = frame.size
    j = int(logits.reshape(-1).argmax())
    k, row, col = j // (s * s), (j // s) % s, j % s
    assert k == k_true
    expect = frame.world_to_pixel(place_w)
    assert abs(col - expect[0]) <= stride and abs(row - expect[1]) <= stride


def test_ibc_search_settings_are_inference_only_and_predict_reads_the_new_ones(demos):
    """``set_inference`` (what a run reusing a cached model does) changes what ``predict``
    searches: with one candidate and no resampling the answer is the generator's first
    uniform draw; settings that shape training (``negatives``) are never taken."""
    from c3dm.methods import method

    assert method("ibc").settings.inference_settings() == {"samples", "iters", "noise0",
                                                          "shrink"}
    torch.manual_seed(0)
    policy = make_policy("ibc", demos.space, demos.frame, 3, {**TINY, "samples": 64})
    policy.set_inference({"samples": 1, "iters": 0, "negatives": 3, "hidden": 8})
    assert (policy.cfg.samples, policy.cfg.iters, policy.cfg.negatives) == (1, 0, 256)
    obs = {"image": demos.image[:2], "image_hr": demos.image_hr[:2]}
    action, _ = policy.predict(obs, generator=torch.Generator().manual_seed(5))
    g = torch.Generator().manual_seed(5)
    first = (torch.rand(2, 1, policy.action_dim, generator=g) * 2 - 1) * policy.latent_active
    want = policy.to_world(policy.action_from_latent(first[:, 0]))
    np.testing.assert_allclose(action, want, atol=1e-6)


def test_ibc_dfo_negatives_are_the_counter_examples_the_model_rates_best(demos):
    """``dfo_negatives``: that fraction of the counter-examples comes from the DFO search on
    the current model, so they have lower energies than uniform draws and make the InfoNCE loss
    harder; at its default (0) the model's key is the one recorded before the setting existed."""
    from c3dm.spec import resolve, stage_keys

    torch.manual_seed(0)
    policy = make_policy("ibc", demos.space, demos.frame, 3, {**TINY, "negatives": 64})
    policy.set_image_stats(demos)
    with torch.no_grad():
        emb = policy.encoder(policy.full_view(*policy.obs_tensors(
            {"image": demos.image, "image_hr": demos.image_hr})))
        g = torch.Generator().manual_seed(1)
        uniform = policy._energy(emb, policy._uniform(4, 64, g))
        hard = policy._energy(emb, policy._search(emb, 64, g, 3, 0.33, 0.5))
    assert hard.mean() < uniform.mean()
    image_hr, background = policy.obs_tensors({"image_hr": demos.image_hr})
    batch = {"image_hr": image_hr, "background": background,
             "action": torch.as_tensor(demos.space.normalize(demos.action), dtype=torch.float32)}
    losses = {}
    for frac in (0.0, 1.0):
        policy.cfg = policy.cfg.model_copy(update={"dfo_negatives": frac})
        with torch.no_grad():
            losses[frac] = float(policy.compute_loss(batch, torch.Generator().manual_seed(2)))
    assert losses[1.0] > losses[0.0]
    keys = [stage_keys(resolve({"method": "ibc", "policy": p}))["model"]
            for p in ({}, {"dfo_negatives": 0.0}, {"dfo_negatives": 0.5})]
    assert keys[0] == keys[1] != keys[2]


def test_ibc_data_bounds_draw_inside_the_demonstrations_range(demos):
    """``bounds: data``: counter-examples and search candidates lie within the demonstrations'
    range per latent dimension (5 % wider each side), so a dimension the demonstrations hold
    constant is constant in every draw; ``space`` (the default) draws over [-1, 1]."""
    torch.manual_seed(0)
    space_pol = make_policy("ibc", demos.space, demos.frame, 3, {**TINY, "samples": 64})
    data_pol = make_policy("ibc", demos.space, demos.frame, 3,
                           {**TINY, "samples": 64, "bounds": "data"})
    for p in (space_pol, data_pol):
        p.set_image_stats(demos)
    a = torch.as_tensor(demos.space.normalize(demos.action), dtype=torch.float32)
    z = data_pol.action_latent(a)
    lo, hi = z.min(0).values, z.max(0).values
    pad = 0.05 * (hi - lo) + 1e-6
    for draw in (data_pol._uniform(4, 512, torch.Generator().manual_seed(0)),
                 data_pol._search(torch.zeros(4, 32), 64, torch.Generator().manual_seed(0),
                                  3, 0.33, 0.5)):
        active = data_pol.latent_active.bool()
        assert (draw[..., active] >= (lo - pad)[active]).all()
        assert (draw[..., active] <= (hi + pad)[active]).all()
    assert torch.equal(space_pol.sample_lo, -torch.ones_like(space_pol.sample_lo))
    wide = space_pol._uniform(1, 4096, torch.Generator().manual_seed(0))[0]
    assert (wide.min(0).values[space_pol.latent_active.bool()] < -0.99).all()
    # the bounds travel with the model
    state = data_pol.state_dict()
    assert torch.equal(state["sample_lo"], data_pol.sample_lo)


def test_ibc_pose_negatives_draw_one_pose_and_keep_the_other(demos):
    """``pose_negatives``: that fraction of the uniform counter-examples differs from the
    demonstration in the pick only or in the place only (about half each); the rest are joint
    draws; at its default (0) the model's key is the one recorded before the setting existed."""
    from c3dm.spec import resolve, stage_keys

    torch.manual_seed(0)
    policy = make_policy("ibc", demos.space, demos.frame, 3, {**TINY, "negatives": 64})
    policy.set_image_stats(demos)
    z = policy.action_latent(torch.as_tensor(demos.space.normalize(demos.action),
                                             dtype=torch.float32))
    draws = policy._uniform(4, 400, torch.Generator().manual_seed(0))
    mixed = policy._one_pose(z, draws, torch.Generator().manual_seed(1))
    pd, active = policy.pose_dim, policy.latent_active.bool()
    same = (mixed == z[:, None]) | ~active  # per dimension: the demonstration's value
    pick_kept = same[..., :pd].all(-1)
    place_kept = same[..., pd:].all(-1)
    assert (pick_kept ^ place_kept).all()  # exactly one pose kept in every draw
    assert 0.4 < pick_kept.float().mean() < 0.6
    # the other pose is the uniform draw's
    assert torch.equal(mixed[..., :pd][place_kept], draws[..., :pd][place_kept])
    assert torch.equal(mixed[..., pd:][pick_kept], draws[..., pd:][pick_kept])
    keys = [stage_keys(resolve({"method": "ibc", "policy": p}))["model"]
            for p in ({}, {"pose_negatives": 0.0}, {"pose_negatives": 0.5})]
    assert keys[0] == keys[1] != keys[2]
    # training with them runs and gives a finite loss
    image_hr, background = policy.obs_tensors({"image_hr": demos.image_hr})
    batch = {"image_hr": image_hr, "background": background,
             "action": torch.as_tensor(demos.space.normalize(demos.action), dtype=torch.float32)}
    policy.cfg = policy.cfg.model_copy(update={"pose_negatives": 0.5})
    assert torch.isfinite(policy.compute_loss(batch, torch.Generator().manual_seed(2)))


def test_an_ibc_model_saved_before_the_sampling_bounds_loads_with_the_spaces_bounds(demos,
                                                                                 tmp_path):
    from c3dm.policies import load_policy

    torch.manual_seed(0)
    policy = make_policy("ibc", demos.space, demos.frame, 3, {**TINY, "samples": 64})
    policy.set_image_stats(demos)
    policy.save(tmp_path / "model.pt")
    saved = torch.load(tmp_path / "model.pt", weights_only=False)
    for k in ("sample_lo", "sample_hi"):
        del saved["state"][k]  # as a checkpoint of the code before them
    torch.save(saved, tmp_path / "old.pt")
    old = load_policy(tmp_path / "old.pt")
    assert torch.equal(old.sample_lo, -torch.ones_like(old.sample_lo))
    obs = {"image": demos.image[:2], "image_hr": demos.image_hr[:2]}
    a, _ = old.predict(obs, generator=torch.Generator().manual_seed(3))
    b, _ = policy.predict(obs, generator=torch.Generator().manual_seed(3))
    np.testing.assert_allclose(a, b, atol=1e-6)
