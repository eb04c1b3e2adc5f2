"""``train_depth_noise``: the evaluation's sensor model drawn afresh on every training batch
(:class:`c3dm.train.DepthAugment`), on real recorded height-map demonstrations."""

import numpy as np
import pytest
import torch

from c3dm.golden import TINY
from c3dm.policies import make_policy
from c3dm.policies.images import DemoTensors
from c3dm.sim.demos import read_demos, record_demos
from c3dm.sim.depth_noise import MODELS, add_noise, edge_band, noise_with_band
from c3dm.train import DepthAugment, Trainer


@pytest.fixture(scope="module")
def depth_demos(tmp_path_factory):
    path = tmp_path_factory.mktemp("demos") / "kitting.mcap"
    record_demos("kitting-part", "pybullet", 2, 0, path, observation="depth", image_size=32)
    return read_demos(path)


def test_each_batch_gets_a_fresh_draw_of_the_evaluation_noise(depth_demos):
    aug = DepthAugment(depth_demos, "camera")
    clean = DemoTensors(depth_demos).batch(torch.tensor([0, 1, 0]))["image_hr"]
    gen = torch.Generator().manual_seed(3)
    state = gen.get_state()
    noisy = aug(clean, torch.tensor([0, 1, 0]), gen)
    again = aug(clean, torch.tensor([0, 1, 0]), torch.Generator().manual_seed(3))
    later = aug(clean, torch.tensor([0, 1, 0]), gen)
    assert noisy.shape == clean.shape and noisy.dtype == torch.float32
    assert torch.equal(noisy, again) and not torch.equal(noisy, later)  # seeded by the trainer
    assert not torch.equal(noisy[0], noisy[2])  # the same demonstration, two draws
    mm = noisy.numpy() * 1000
    assert np.allclose(np.round(mm), mm, atol=1e-3)  # the sensor's 1 mm grid
    # dropout (a pixel read as the table) only inside the clean map's edge band
    band = torch.from_numpy(aug.band[[0, 1, 0]])[:, None]
    lost = (noisy == MODELS["camera"].fill_m) & (clean > 0.01)
    assert lost.any() and not (lost & ~band).any()
    kept = (noisy - clean).abs()[(clean > 0.01) & ~lost]  # on the parts (the table clips)
    assert 2e-4 < float(kept.mean()) < 3e-3  # millimetres, not centimetres
    gen.set_state(state)  # the same function as the evaluation's, for one map
    rng = np.random.default_rng(int(torch.randint(0, 2**62, (1,), generator=gen)))
    mpp = depth_demos.frame.metres_per_px(0.0)
    one = noise_with_band(clean[:1, 0].numpy(), aug.band[:1], rng, "camera")
    rng2 = np.random.default_rng(int(torch.randint(0, 2**62, (1,),
                                                   generator=torch.Generator().manual_seed(3))))
    ref = add_noise(clean[0, 0].numpy(), rng2, "camera", metres_per_px=mpp)
    np.testing.assert_array_equal(one[0].astype(np.float32), ref)
    np.testing.assert_array_equal(aug.band[0], edge_band(clean[0, 0].numpy(), "camera", mpp))


def test_the_mix_leaves_about_half_of_the_samples_exact_and_noises_the_rest(depth_demos):
    idx = torch.tensor([0, 1] * 20)
    clean = DemoTensors(depth_demos).batch(idx)["image_hr"]
    gen = torch.Generator().manual_seed(5)
    state = gen.get_state()
    mixed = DepthAugment(depth_demos, "camera-mix")(clean, idx, gen)
    exact = [bool(torch.equal(m, c)) for m, c in zip(mixed, clean, strict=True)]
    assert 8 <= sum(exact) <= 32  # 40 samples at 1/2 (binomial, seeded)
    gen.set_state(state)  # the noised ones are the plain model's draws, sample for sample
    full = DepthAugment(depth_demos, "camera")(clean, idx, gen)
    for m, f, e in zip(mixed, full, exact, strict=True):
        assert torch.equal(m, f) != e
    np.testing.assert_array_equal(DepthAugment(depth_demos, "camera-mix").band,
                                  DepthAugment(depth_demos, "camera").band)


def test_training_with_noise_is_reproducible_and_differs_from_clean(depth_demos):
    def losses(noise: str) -> list[float]:
        torch.manual_seed(0)
        policy = make_policy("conv-mlp", depth_demos.space, depth_demos.frame, 1, TINY)
        trainer = Trainer(policy, depth_demos, 3, 2, 1e-3, 0, epoch_steps=1,
                          depth_noise=noise)
        return trainer.run(progress=False)["losses"]

    noisy = losses("camera")
    assert noisy == losses("camera") and noisy != losses("none")


def test_rgb_demonstrations_are_refused_with_the_model_named(tmp_path):
    path = tmp_path / "rgb.mcap"
    record_demos("place-red-in-green", "pybullet", 1, 0, path, image_size=16)
    with pytest.raises(ValueError, match="depth noise 'camera' needs height-map"):
        DepthAugment(read_demos(path), "camera")
