"""Contract tests over every registered policy (and C3DM's variants)."""

import numpy as np
import pytest
import torch
from policy_contract import TINY, check_policy_contract, contract_cases

from c3dm import diffusion as D
from c3dm.methods import ConfigError, methods
from c3dm.policies import make_policy
from c3dm.policies.images import DemoTensors
from c3dm.synthetic import make_demos

CASES = [(name, case, settings) for name in methods() for case, settings in
         contract_cases(name)]
EXTRA = [("c3dm", "circle", {"yaw_circle": True}),
         ("c3dm", "everything", {"yaw_noise": 3.0, "noise_draws": 4, "drift": True,
                                 "yaw_weight": 3.0, "t_small": 0.75, "t_small_max": 0.2}),
         ("c3dm", "bf16", {"precision": "bf16"}),
         ("c3dm", "feature-zoom", {"zoom_space": "features", "feature_size": 64,
                                   "noisy_samples": 2}),
         ("transporter", "bf16", {"precision": "bf16"}),
         ("conv-mlp", "circle", {"yaw_circle": True}),
         ("ibc", "circle", {"negatives": 16, "samples": 64, "yaw_circle": True})]


@pytest.fixture(scope="module")
def demos():
    return make_demos(range(6), size=32)


def _make(name, settings, demos):
    policy = make_policy(name, demos.space, demos.frame, 3, {**TINY, **settings})
    policy.set_image_stats(demos)
    return policy


@pytest.mark.parametrize("name,case,settings", CASES + EXTRA,
                         ids=[f"{n}-{c}" for n, c, _ in CASES + EXTRA])
def test_policy_contract(name, case, settings, demos, tmp_path):
    check_policy_contract(name, settings, demos, tmp_path)


def test_config_errors_name_the_bad_value_and_the_valid_ones(demos):
    with pytest.raises(ConfigError, match=r"constrain='crop'.*'zoom' or 'mask'"):
        make_policy("c3dm", demos.space, demos.frame, 3, {"constrain": "crop"})
    with pytest.raises(ConfigError, match="timesteps=5: unknown setting"):
        make_policy("conv-mlp", demos.space, demos.frame, 3, {"timesteps": 5})
    with pytest.raises(ConfigError, match="valid: c3dm, .*diffusion-policy"):
        make_policy("transporter-x", demos.space, demos.frame, 3)
    with pytest.raises(ConfigError, match="drift='yes'"):
        make_policy("c3dm", demos.space, demos.frame, 3, {"drift": "yes"})
    with pytest.raises(ConfigError, match="jitter_max=1.0"):
        make_policy("c3dm", demos.space, demos.frame, 3, {"jitter_max": 1.0})
    with pytest.raises(ConfigError, match="yaw_noise=0"):
        make_policy("c3dm", demos.space, demos.frame, 3, {"yaw_noise": 0})
    with pytest.raises(ConfigError, match="noise_draws"):
        make_policy("c3dm", demos.space, demos.frame, 3, {"noise_draws": 0})
    with pytest.raises(ConfigError, match="zoom_space='features' needs constrain='zoom'"):
        make_policy("c3dm", demos.space, demos.frame, 3, {"zoom_space": "features",
                                                          "constrain": "mask"})
    with pytest.raises(ConfigError, match="feature_size"):
        make_policy("c3dm", demos.space, demos.frame, 3, {"feature_size": 100})


@pytest.mark.parametrize("drift,circle,yaw_noise", [(False, False, 1.0), (True, False, 1.0),
                                                    (False, True, 1.0), (False, False, 3.0),
                                                    (True, True, 3.0)])
@pytest.mark.parametrize("constrain", ["zoom", "mask", "feature-zoom"])
def test_fddp_with_oracle_denoiser_converges_to_target(drift, circle, yaw_noise, constrain,
                                                       demos):
    """Algorithm 2 with an eps_theta that returns the true noise lands on the demonstration
    (also with the yaw as a point on the circle, and with the yaw's noise scaled)."""
    space = {"zoom_space": "features", "feature_size": 64} if constrain == "feature-zoom" else {}
    policy = _make("c3dm", {"drift": drift, "constrain": constrain.removeprefix("feature-"),
                            "yaw_circle": circle, "yaw_noise": yaw_noise, **space}, demos)
    target = torch.as_tensor(demos.space.normalize(demos.action[:4]), dtype=torch.float32)

    def oracle(emb, a_t, t, chain, cond, g, c, half):
        a0 = torch.where(chain[:, None] == 0, policy.pose_latent(target[:, :6]),
                         policy.pose_latent(target[:, 6:]))
        ab = D.alpha_bar(t)[:, None]
        return (a_t - (ab.sqrt() if drift else 1.0) * a0) / ((1 - ab).sqrt()
                                                              * policy.noise_scale)

    policy._denoise = oracle
    action, trace = policy.predict({"image": demos.image[:4], "image_hr": demos.image_hr[:4]},
                                   generator=torch.Generator().manual_seed(0))
    assert np.allclose(action, demos.action[:4], atol=1e-4)
    for chain in ("pick", "place"):
        tr = trace[chain]
        assert tr["a0_hat"].shape == (10, 4, policy.pose_dim)
        assert tr["fixation_px"].shape == (10, 4, 2)
        assert np.allclose(tr["t"], np.linspace(1, 0.1, 10))
        # windows shrink from the whole image to the final ratio (the mask's floor holds last)
        assert np.all(np.diff(tr["window_half"], axis=0) <= 1e-6)
        assert np.allclose(tr["window_half"][0], 1.0)
        final = 0.2 + 0.8 * 0.1 if constrain != "mask" else 0.2
        assert np.allclose(tr["window_half"][-1], final)
        # after the first step every fixation point is the target's pixel
        off = 0 if chain == "pick" else 6
        px = demos.frame.world_to_pixel(demos.action[:4, off:off + 2])
        assert np.allclose(tr["fixation_px"][1:], px[None], atol=1e-3)


def test_window_frame_is_what_the_denoiser_sees(demos):
    """Zoom re-expresses the noisy pose's x, y in the window; noise stays global."""
    policy = _make("c3dm", {"yaw_circle": False}, demos)  # a 6-number pose
    seen = {}
    orig = policy.denoiser.forward

    def spy(x):
        seen["x"] = x
        return orig(x)

    policy.denoiser.forward = spy
    b = 3
    a_t = torch.tensor([[0.5, -0.5, 0, 0.1, 0, 0]]).repeat(b, 1)
    g = policy.g_from_a[0]
    c = torch.tensor([[0.5, 0.5]]).repeat(b, 1)
    half = torch.full((b,), 0.25)
    emb = torch.zeros(b, policy.cfg.embed)
    policy._denoise(emb, a_t, torch.full((b,), 0.3), torch.zeros(b, dtype=torch.long),
                    torch.zeros(b, 6), g, c, half)
    a_in = seen["x"][:, policy.cfg.embed:policy.cfg.embed + 6]
    # grid of (0.5, -0.5) is (0.5, 0.5): the window's centre, so the window frame's origin
    assert torch.allclose(a_in[:, :2], torch.zeros(b, 2), atol=1e-6)
    assert torch.allclose(a_in[:, 2:], a_t[:, 2:])


def test_window_input_gives_the_denoiser_the_window_the_zoom_hides(demos):
    """``window_input``: the window's centre and half-side are the denoiser's last three inputs
    (zoom only); off (the default), two windows that show the same pixels and the same
    window-frame pose give the same noise; on, they do not; the default keeps the model's key."""
    from c3dm.spec import resolve, stage_keys

    torch.manual_seed(0)
    off = _make("c3dm", {"yaw_circle": False, "drift": True}, demos)
    on = _make("c3dm", {"yaw_circle": False, "drift": True, "window_input": True}, demos)
    assert on.denoiser.l1.in_features == off.denoiser.l1.in_features + 3
    b, g = 2, off.g_from_a[0]
    half = torch.full((b,), 0.25)
    emb = torch.zeros(b, off.cfg.embed)
    t, chain, cond = torch.full((b,), 0.5), torch.zeros(b, dtype=torch.long), torch.zeros(b, 6)
    c = torch.tensor([[0.0, 0.0], [0.6, -0.4]])
    # the same pose in each window's frame: a_t at the window's centre, in action units
    a_t = torch.zeros(b, 6)
    a_t[:, :2] = torch.linalg.solve(g[:2, :2], (c - g[:2, 2]).T).T
    outs = {name: p._denoise(emb, a_t, t, chain, cond, g, c, half) for name, p in
            (("off", off), ("on", on))}
    assert torch.allclose(outs["off"][0], outs["off"][1], atol=1e-6)
    assert not torch.allclose(outs["on"][0], outs["on"][1], atol=1e-4)
    with pytest.raises(ConfigError, match="window_input"):
        _make("c3dm", {"constrain": "mask", "window_input": True}, demos)
    keys = [stage_keys(resolve({"method": "c3dm", "policy": p}))["model"]
            for p in ({}, {"window_input": False}, {"window_input": True})]
    assert keys[0] == keys[1] != keys[2]


def test_short_training_reduces_loss(demos):
    from c3dm.train import train

    policy = _make("c3dm", {}, demos)
    batch = DemoTensors(demos).batch(torch.arange(len(demos)).repeat(8))

    def held_loss():
        with torch.no_grad():
            return float(policy.compute_loss(batch, torch.Generator().manual_seed(9)))

    before = held_loss()
    stats = train(policy, demos, steps=150, batch_size=8, lr=3e-3, seed=0, progress=False)
    assert held_loss() < 0.7 * before
    assert stats["images_per_s"] > 0 and len(stats["losses"]) == 150


def test_periodic_yaw_as_a_point_on_the_circle(demos):
    """``yaw_circle``: the networks see a periodic yaw as (cos, sin), so the two ends of its
    range are one point, and the latent action maps back to the same action."""
    policy = _make("diffusion-policy", {"yaw_circle": True}, demos)
    assert policy.pose_dim == 7 and policy.action_dim == 14
    a = torch.rand(50, 12, generator=torch.Generator().manual_seed(0)) * 2 - 1
    assert torch.allclose(policy.action_from_latent(policy.action_latent(a)), a, atol=1e-5)
    ends = torch.zeros(2, 6)
    ends[0, 3], ends[1, 3] = -0.999, 0.999
    lat = policy.pose_latent(ends)
    assert float((lat[0] - lat[1]).abs().max()) < 0.01
    assert _make("diffusion-policy", {}, demos).action_dim == 14  # on by default
    assert _make("diffusion-policy", {"yaw_circle": False}, demos).action_dim == 12
    from c3dm.frames import ActionSpace

    mixed = ActionSpace(demos.space.low, demos.space.high,
                        tuple([False] * 3 + [True] + [False] * 8))
    with pytest.raises(ConfigError, match="same periodic dimensions"):
        make_policy("conv-mlp", mixed, demos.frame, 3, {"yaw_circle": True})


def test_chain_planes_reach_the_encoder(demos):
    """``chain_input: planes``: the chain's one-hot enters the encoder as constant image planes,
    so the same view gives the two chains different embeddings."""
    policy = _make("c3dm", {"chain_input": "planes"}, demos)
    assert policy.encoder.stem[0].in_channels == 3 + 2
    seen = []
    orig = policy.encoder.forward
    policy.encoder.forward = lambda x: seen.append(x) or orig(x)
    b = 2
    img = torch.rand(b, 3, 32, 32)
    for k in (0, 1):
        policy._embed(img, torch.full((b,), k, dtype=torch.long))
    assert torch.equal(seen[0][:, :3], img) and torch.equal(seen[1][:, :3], img)
    assert torch.all(seen[0][:, 3] == 1) and torch.all(seen[0][:, 4] == 0)
    assert torch.all(seen[1][:, 3] == 0) and torch.all(seen[1][:, 4] == 1)


@pytest.mark.parametrize("circle", [False, True])
def test_yaw_noise_scales_the_noise_of_the_yaw_only(circle, demos):
    """``yaw_noise`` K: the periodic (yaw) latent dimensions are noised with K sigma(t), the
    others with sigma(t), and the training target is still the unit noise."""
    policy = _make("c3dm", {"yaw_noise": 3.0, "yaw_circle": circle, "t_min": 0.5,
                            "t_power": 1.0, "t_small": 0.0, "rotate_aug": False}, demos)
    yaw = [3, 4] if circle else [3]
    expected = torch.ones(policy.pose_dim)
    expected[yaw] = 3.0
    assert torch.equal(policy.noise_scale, expected)
    seen = {}
    orig = policy.denoiser.forward
    policy.denoiser.forward = lambda x: seen.setdefault("x", x) is None or orig(x)
    n = 4000
    batch = DemoTensors(demos).batch(torch.zeros(n, dtype=torch.long))
    torch.manual_seed(0)
    with torch.no_grad():
        policy.compute_loss(batch, torch.Generator().manual_seed(1))
    e = policy.cfg.embed
    a_in = seen["x"][:, e:e + policy.pose_dim]  # x, y in the window's frame; the rest global
    t = torch.as_tensor(0.75)  # t ~ U(0.5, 1): E[sigma^2] = E[t] (linear schedule)
    a0 = policy.pose_latent(batch["action"][:1, :6])[0]
    var = (a_in[:, 2:] - a0[2:]).pow(2).mean(0)
    sig2 = float(1 - D.alpha_bar(t))
    for k in range(2, policy.pose_dim):
        want = sig2 * (9.0 if k in yaw else 1.0)
        assert abs(float(var[k - 2]) / want - 1) < 0.1, (k, float(var[k - 2]), want)


def test_noise_draws_share_one_encoder_pass_per_view(demos):
    """``noise_draws`` M: each constrained view is encoded once and denoised with M noises."""
    policy = _make("c3dm", {"noise_draws": 5}, demos)
    rows = {"encoder": 0, "denoiser": 0}

    def counted(name, forward):
        def wrapper(x):
            rows[name] += len(x)
            return forward(x)
        return wrapper

    policy.encoder.forward = counted("encoder", policy.encoder.forward)
    policy.denoiser.forward = counted("denoiser", policy.denoiser.forward)
    batch = DemoTensors(demos).batch(torch.arange(len(demos)))
    loss = policy.compute_loss(batch, torch.Generator().manual_seed(0))
    loss.backward()
    assert rows == {"encoder": len(demos), "denoiser": 5 * len(demos)}
    assert policy.encoder.stem[0].weight.grad is not None


@pytest.mark.parametrize("name", ["c3dm", "transporter"])
def test_bf16_precision_runs_the_convolutions_in_bfloat16_only(name, demos):
    """``precision: bf16``: the convolutions compute in bfloat16 (their outputs inside the
    encoder are bf16), the features and losses come out fp32 and close to fp32's."""
    seen = []
    fp32, bf16 = (_make(name, {"precision": p}, demos) for p in ("fp32", "bf16"))
    bf16.load_state_dict(fp32.state_dict())
    conv = bf16.encoder.stem[0]
    hook = conv.register_forward_hook(lambda _m, _i, out: seen.append(out.dtype))
    batch = DemoTensors(demos).batch(torch.arange(len(demos)))
    with torch.no_grad():
        losses = [float(p.compute_loss(batch, torch.Generator().manual_seed(3)))
                  for p in (fp32, bf16)]
    hook.remove()
    assert seen and set(seen) == {torch.bfloat16}
    assert losses[1] == pytest.approx(losses[0], rel=0.05) and losses[1] != losses[0]
    x = torch.rand(2, bf16.encoder.stem[0].in_channels, 32, 32)
    assert bf16.encoder.features(x).dtype == torch.float32


def test_feature_zoom_cuts_the_window_from_the_feature_map(demos):
    """Feature-space zoom: the whole-image window is the feature map average-pooled to the
    cells a ``size`` px view gives; a quarter window is that quarter of the map; the image is
    encoded once per chain at inference, whatever T is. (One sample per output cell, so the
    bilinear samples fall on cell centres and corners and the checks are exact.)"""
    policy = _make("c3dm", {"zoom_space": "features", "feature_size": 64, "supersample": 1},
                   demos)
    hr = torch.as_tensor(demos.image_hr[:2]).permute(0, 3, 1, 2).float() / 255
    bg = torch.zeros(2, 3)
    chain = torch.zeros(2, dtype=torch.long)
    fmap = policy._feature_map(hr, bg, chain, None)
    assert fmap.shape[-1] == 64 // 16  # 4 cells; a 32 px view gives 2
    whole = policy._feature_embed(fmap, torch.zeros(2, 2), torch.ones(2))
    assert torch.allclose(whole, policy.encoder.mlp(torch.nn.functional.avg_pool2d(fmap, 2)),
                          atol=1e-5)
    # the top-left quarter (centre (-0.5, -0.5), half-side 0.5) is the top-left 2 x 2 cells
    quarter = policy._feature_embed(fmap, torch.full((2, 2), -0.5), torch.full((2,), 0.5))
    assert torch.allclose(quarter, policy.encoder.mlp(fmap[:, :, :2, :2]), atol=1e-5)
    calls = []
    orig = policy.encoder.features
    policy.encoder.features = lambda x: calls.append(x.shape) or orig(x)
    policy.predict({"image": demos.image[:2], "image_hr": demos.image_hr[:2]},
                   generator=torch.Generator().manual_seed(0), options={"timesteps": 6})
    assert calls == [(2, 5, 64, 64)] * 2  # one 64 px encoding per chain, no per-step pass
