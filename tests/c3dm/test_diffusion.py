import math

import pytest
import torch

from c3dm import diffusion as D


@pytest.mark.parametrize("schedule", D.SCHEDULES)
def test_schedule_endpoints_and_monotone(schedule):
    t = torch.linspace(0, 1, 101)
    ab = D.alpha_bar(t, schedule)
    assert ab[0] == pytest.approx(1.0)
    assert ab[-1] == pytest.approx(D.ALPHA_BAR_MIN, rel=1e-3)
    assert torch.all(ab[1:] <= ab[:-1])
    assert torch.all(ab < 1.0 + 1e-7) and torch.all(ab > 0)


def test_schedule_formulas():
    t = torch.tensor([0.25, 0.5])
    assert torch.allclose(D.alpha_bar(t, "linear"), 1 - (1 - D.ALPHA_BAR_MIN) * t)
    assert torch.allclose(D.alpha_bar(t, "cos2"), torch.cos(math.pi * t / 2) ** 2)
    with pytest.raises(ValueError, match="valid: linear, cos2"):
        D.alpha_bar(t, "quadratic")


@pytest.mark.parametrize("drift", [False, True])
@pytest.mark.parametrize("schedule", D.SCHEDULES)
@pytest.mark.parametrize("tval", [0.1, 0.5, 0.9])
def test_marginal_mean_and_variance(drift, schedule, tval):
    n = 200_000
    gen = torch.Generator().manual_seed(0)
    a0 = torch.tensor([0.7, -0.4, 0.0]).expand(n, 3)
    t = torch.full((n,), tval)
    eps = torch.randn(n, 3, generator=gen)
    a_t = D.add_noise(a0, eps, t, drift, schedule)
    ab = float(D.alpha_bar(torch.tensor(tval), schedule))
    mean = math.sqrt(ab) * a0[0] if drift else a0[0]
    assert torch.allclose(a_t.mean(0), mean, atol=0.01)
    assert torch.allclose(a_t.var(0), torch.full((3,), 1 - ab), rtol=0.02)


@pytest.mark.parametrize("drift", [False, True])
def test_predict_a0_inverts_noising(drift):
    gen = torch.Generator().manual_seed(1)
    a0 = torch.rand(64, 6, generator=gen) * 2 - 1
    eps = torch.randn(64, 6, generator=gen)
    t = torch.rand(64, generator=gen) * 0.98 + 0.01
    a_t = D.add_noise(a0, eps, t, drift)
    assert torch.allclose(D.predict_a0(a_t, eps, t, drift, clip=False), a0, atol=1e-4)


def test_no_drift_reverse_matches_appendix():
    # appendix: mu = a_t - sqrt(1 - ab_t) eps_hat, sigma = sqrt(1 - ab_{t-1})
    a_t, eps_hat = torch.tensor([[0.3, -0.2]]), torch.tensor([[0.5, 0.1]])
    t, t_prev = torch.tensor([0.6]), torch.tensor([0.5])
    mu = D.predict_a0(a_t, eps_hat, t, drift=False, clip=False)
    assert torch.allclose(mu, a_t - D.sigma(t) * eps_hat)
    noise = torch.tensor([[1.0, -1.0]])
    nxt = D.add_noise(mu, noise, t_prev, drift=False)
    assert torch.allclose(nxt, mu + D.sigma(t_prev) * noise)


def test_drift_reverse_matches_appendix():
    # appendix: mu = sqrt(ab_{t-1} / ab_t) (a_t - sqrt(1 - ab_t) eps_hat)
    a_t, eps_hat = torch.tensor([[0.3, -0.2]]), torch.tensor([[0.5, 0.1]])
    t, t_prev = torch.tensor([0.6]), torch.tensor([0.5])
    ab, ab_prev = D.alpha_bar(t), D.alpha_bar(t_prev)
    a0 = D.predict_a0(a_t, eps_hat, t, drift=True, clip=False)
    mu = D.add_noise(a0, torch.zeros_like(a0), t_prev, drift=True)
    assert torch.allclose(mu, (ab_prev / ab).sqrt() * (a_t - (1 - ab).sqrt() * eps_hat))


def test_inference_times_and_training_times():
    times = D.inference_times(10)
    assert len(times) == 11 and times[0] == 1 and times[-1] == 0
    assert torch.allclose(times[:-1] - times[1:], torch.full((10,), 0.1))
    with pytest.raises(ValueError):
        D.inference_times(0)
    gen = torch.Generator().manual_seed(0)
    u = D.sample_train_times(100_000, gen, 1.0)
    assert float(u.min()) >= 0 and float(u.max()) <= 1
    assert float(u.mean()) == pytest.approx(0.5, abs=0.01)
    sq = D.sample_train_times(100_000, gen, 2.0)
    assert float(sq.mean()) == pytest.approx(1 / 3, abs=0.01)
    floored = D.sample_train_times(100_000, gen, 2.0, t_min=0.05)
    assert float(floored.min()) >= 0.05 and float(floored.max()) <= 1.0
    assert float(floored.mean()) == pytest.approx(0.05 + 0.95 / 3, abs=0.01)
    # the mixture: a share `small` from U(t_min, small_max), the rest from the power law
    mix = D.sample_train_times(100_000, gen, 0.5, 0.05, small=0.4, small_max=0.3)
    assert float(mix.min()) >= 0.05 and float(mix.max()) <= 1.0
    below = float((mix < 0.3).float().mean())  # u^0.5 law: P(t < 0.3) = (0.25 / 0.95)^2
    assert below == pytest.approx(0.4 + 0.6 * (0.25 / 0.95) ** 2, abs=0.01)
    assert float(mix.mean()) == pytest.approx(0.4 * 0.175 + 0.6 * (0.05 + 0.95 * 2 / 3),
                                              abs=0.01)


def test_timestep_encoding_shape():
    enc = D.timestep_encoding(torch.tensor([0.0, 0.5, 1.0]), 64)
    assert enc.shape == (3, 64)
    assert not torch.allclose(enc[1], enc[2])
