"""The Gaussian diffusion core against closed forms computed independently here (numpy, float64)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mospa.diffusion import (
    GaussianDiffusion,
    Inpaint,
    condition_dropout_masks,
    cosine_betas,
    guidance_conditions,
    guided,
    linear_betas,
    sample_timesteps,
    space_timesteps,
    trained_null_conditions,
)

T = 1000


def _cos_abar(t, n, s=0.008):
    """The Nichol & Dhariwal alpha_bar written out again, independently of mospa."""
    f = lambda u: np.cos(((u / n) + s) / (1 + s) * np.pi / 2) ** 2  # noqa: E731
    return f(np.asarray(t, dtype=np.float64)) / f(0.0)


@pytest.fixture(scope="module")
def diffusion():
    return GaussianDiffusion(cosine_betas(T))


# ------------------------------------------------------------------ schedules


def test_cosine_betas_closed_form():
    betas = cosine_betas(T)
    assert betas.dtype == np.float64 and betas.shape == (T,)
    abar = _cos_abar(np.arange(T + 1), T)
    expected = np.minimum(1.0 - abar[1:] / abar[:-1], 0.999)
    np.testing.assert_allclose(betas, expected, rtol=1e-12, atol=0)
    assert betas.max() == pytest.approx(0.999)  # the clip bites at the end
    assert np.all(betas > 0)
    cum = np.cumprod(1.0 - betas)
    assert np.all(np.diff(cum) < 0)  # strictly decreasing alpha_bar
    # Away from the clipped tail, the discrete alpha_bar is the continuous one at t + 1.
    unclipped = 1.0 - abar[1:] / abar[:-1] < 0.999
    first_clip = int(np.argmin(unclipped)) if not unclipped.all() else T
    np.testing.assert_allclose(cum[:first_clip], abar[1 : first_clip + 1], rtol=1e-10)
    assert cum[0] == pytest.approx(1 - betas[0]) and cum[0] > 0.9999


def test_linear_betas():
    b = linear_betas(T)
    assert b[0] == pytest.approx(1e-4) and b[-1] == pytest.approx(0.02)
    assert np.all(np.diff(b) > 0)


# ------------------------------------------------------------------ forward process


def test_q_sample_statistics(diffusion):
    g = torch.Generator().manual_seed(0)
    n = 200_000
    x0 = torch.tensor([[1.5, -0.5, 0.0]], dtype=torch.float64).expand(n, 3)
    abar = np.cumprod(1.0 - cosine_betas(T))
    for t in (0, 10, 400, 999):
        xt = diffusion.q_sample(x0, torch.full((n,), t), generator=g)
        assert xt.dtype == torch.float64
        mean, var = xt.mean(0).numpy(), xt.var(0).numpy()
        sd = math.sqrt(1 - abar[t])
        np.testing.assert_allclose(mean, math.sqrt(abar[t]) * x0[0].numpy(), atol=5 * sd / math.sqrt(n) + 1e-12)
        np.testing.assert_allclose(var, np.full(3, 1 - abar[t]), rtol=0.02)


def test_posterior_matches_bayes(diffusion):
    """q(x_{t-1} | x_t, x_0) from the product of the two Gaussians that define it."""
    betas = cosine_betas(T)
    alphas = 1.0 - betas
    abar = np.cumprod(alphas)
    rng = np.random.default_rng(0)
    ts = np.array([0, 1, 2, 50, 500, 998, 999])
    x0 = rng.normal(size=(len(ts), 4))
    xt = rng.normal(size=(len(ts), 4))
    mean, var, log_var = diffusion.q_posterior(torch.from_numpy(x0), torch.from_numpy(xt), torch.from_numpy(ts))
    for k, t in enumerate(ts):
        if t == 0:  # prior on x_{-1} = x_0 is a point mass
            exp_mean, exp_var = x0[k], 0.0
        else:
            # prior x_{t-1} | x_0 ~ N(sqrt(abar_{t-1}) x0, 1 - abar_{t-1});
            # likelihood x_t | x_{t-1} ~ N(sqrt(alpha_t) x_{t-1}, beta_t).
            prior_prec = 1.0 / (1.0 - abar[t - 1])
            lik_prec = alphas[t] / betas[t]
            exp_var = 1.0 / (prior_prec + lik_prec)
            exp_mean = exp_var * (
                prior_prec * math.sqrt(abar[t - 1]) * x0[k] + math.sqrt(alphas[t]) / betas[t] * xt[k]
            )
        np.testing.assert_allclose(mean[k].numpy(), exp_mean, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(var[k].numpy(), exp_var, rtol=1e-9, atol=1e-300)
    # log_var_clipped: log of the variance, t = 0 borrowing t = 1's
    np.testing.assert_allclose(log_var[1:].numpy(), np.log(var[1:].numpy()), rtol=1e-12)
    np.testing.assert_allclose(log_var[0].numpy(), np.log(diffusion.posterior_variance[1]), rtol=1e-12)


def test_x0_eps_round_trip_and_training_targets(diffusion):
    g = torch.Generator().manual_seed(1)
    x0 = torch.randn(5, 6, 3, generator=g, dtype=torch.float64)
    t = torch.tensor([0, 3, 100, 700, 999])
    tt = diffusion.training_targets(x0, t, generator=g)
    assert torch.equal(tt.target, x0)
    eps = diffusion.predict_eps_from_x0(tt.x_t, t, x0)
    torch.testing.assert_close(eps, tt.noise, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(diffusion.predict_x0_from_eps(tt.x_t, t, tt.noise), x0, rtol=1e-9, atol=1e-9)
    eps_diff = GaussianDiffusion(cosine_betas(T), predict="eps")
    tt2 = eps_diff.training_targets(x0, t, noise=tt.noise)
    assert torch.equal(tt2.target, tt.noise) and torch.equal(tt2.x_t, tt.x_t)


def test_dtypes_follow_the_input(diffusion):
    x = torch.randn(2, 4, 3).to(torch.bfloat16)
    t = torch.tensor([5, 900])
    assert diffusion.q_sample(x, t).dtype == torch.bfloat16
    xt32 = torch.randn(2, 4, 3)
    pm = diffusion.p_mean_variance(x, xt32, t)  # bf16 network output, fp32 sample
    assert pm.mean.dtype == pm.pred_x0.dtype == pm.log_var.dtype == torch.float32


# ------------------------------------------------------------------ respacing


@pytest.mark.parametrize("count", [1000, 100, 50, 4, 2, 1])
def test_respacing_keeps_cumulative_alphas(diffusion, count):
    r = diffusion.respaced(count)
    m = r.timestep_map
    assert r.num_steps == count == len(m) and r.original_num_steps == T
    assert m[-1] == T - 1
    if count >= 2:
        assert m[0] == 0
    assert np.all(np.diff(m) > 0)
    np.testing.assert_allclose(r.alphas_cumprod, diffusion.alphas_cumprod[m], rtol=1e-12, atol=0)
    assert np.all((r.betas > 0) & (r.betas <= 1))
    if count == T:
        np.testing.assert_array_equal(m, np.arange(T))
        np.testing.assert_allclose(r.betas, diffusion.betas, rtol=1e-9)


def test_respacing_rule_and_composition(diffusion):
    np.testing.assert_array_equal(space_timesteps(T, 4), [0, 333, 666, 999])
    np.testing.assert_array_equal(space_timesteps(10, 3), [0, 5, 9])  # 4.5 rounds up
    rr = diffusion.respaced(100).respaced(4)
    assert np.all(np.isin(rr.timestep_map, diffusion.respaced(100).timestep_map))
    np.testing.assert_allclose(rr.alphas_cumprod, diffusion.alphas_cumprod[rr.timestep_map], rtol=1e-12)
    with pytest.raises(ValueError):
        diffusion.respaced(0)
    with pytest.raises(ValueError):
        diffusion.respaced(T + 1)


# ------------------------------------------------------------------ sampling


def _oracle(x0, calls=None):
    def model_fn(x, t, cond, drop_mask=None):
        assert t.dtype == torch.long and t.shape == (x.shape[0],)
        if calls is not None:
            calls.append(int(t[0]))
        return x0.to(x.dtype).expand_as(x)

    return model_fn


@pytest.mark.parametrize(
    "sampler,steps,eta",
    [("ddpm", 1000, 0.0), ("ddpm", 100, 0.0), ("ddpm", 4, 0.0), ("ddpm", 1, 0.0),
     ("ddim", 50, 0.0), ("ddim", 50, 1.0), ("ddim", 4, 1.0)],
)
def test_oracle_recovers_x0(diffusion, sampler, steps, eta):
    x0 = torch.linspace(-2, 2, 3 * 8 * 5).reshape(3, 8, 5)
    calls: list[int] = []
    g = torch.Generator().manual_seed(3)
    out = diffusion.sample(_oracle(x0, calls), (3, 8, 5), steps=steps, sampler=sampler, eta=eta, generator=g)
    torch.testing.assert_close(out, x0, rtol=0, atol=1e-4)
    # the network is called once per step with the ORIGINAL timesteps, from T-1 down
    assert calls == list(diffusion.respaced(steps).timestep_map[::-1])
    assert calls[0] == T - 1


def test_oracle_eps_prediction():
    d = GaussianDiffusion(cosine_betas(T), predict="eps")
    x0 = torch.linspace(-1, 1, 2 * 6 * 4, dtype=torch.float64).reshape(2, 6, 4)

    def eps_oracle(x, t, cond):  # the true noise given x_t and the known x0; t is the original step
        return d.predict_eps_from_x0(x, t, x0)

    for steps, sampler in ((1000, "ddpm"), (4, "ddpm"), (10, "ddim")):
        g = torch.Generator().manual_seed(0)
        out = d.sample(eps_oracle, (2, 6, 4), steps=steps, sampler=sampler, generator=g, dtype=torch.float64)
        torch.testing.assert_close(out, x0, rtol=0, atol=1e-4)


def test_sampling_is_reproducible(diffusion):
    def model_fn(x, t, cond):
        return 0.5 * x + cond["a"]

    cond = {"a": torch.ones(2, 4, 3)}
    kw = dict(cond=cond, steps=20)
    a = diffusion.sample(model_fn, (2, 4, 3), generator=torch.Generator().manual_seed(7), **kw)
    b = diffusion.sample(model_fn, (2, 4, 3), generator=torch.Generator().manual_seed(7), **kw)
    c = diffusion.sample(model_fn, (2, 4, 3), generator=torch.Generator().manual_seed(8), **kw)
    assert torch.equal(a, b)
    assert not torch.allclose(a, c)
    d1 = diffusion.sample(model_fn, (2, 4, 3), sampler="ddim", eta=1.0, generator=torch.Generator().manual_seed(7), **kw)
    d2 = diffusion.sample(model_fn, (2, 4, 3), sampler="ddim", eta=1.0, generator=torch.Generator().manual_seed(7), **kw)
    assert torch.equal(d1, d2)
    # DDIM with eta 0 is deterministic given the start noise
    noise = torch.randn(2, 4, 3, generator=torch.Generator().manual_seed(9))
    e1 = diffusion.sample(model_fn, (2, 4, 3), sampler="ddim", noise=noise, generator=torch.Generator().manual_seed(1), **kw)
    e2 = diffusion.sample(model_fn, (2, 4, 3), sampler="ddim", noise=noise, generator=torch.Generator().manual_seed(2), **kw)
    assert torch.equal(e1, e2)


def test_ddim_eta_one_is_ddpm(diffusion):
    """sigma^2 = beta~ makes the DDIM update the DDPM posterior step; both draw the start noise
    then one normal per step (none at the last), so the same seed gives the same sample."""

    def model_fn(x, t, cond):
        return torch.tanh(0.7 * x) + 0.1 * t.view(-1, 1, 1).to(x.dtype) / 1000.0

    kw = dict(steps=25, dtype=torch.float64)
    a = diffusion.sample(model_fn, (3, 5, 2), sampler="ddpm", generator=torch.Generator().manual_seed(4), **kw)
    b = diffusion.sample(model_fn, (3, 5, 2), sampler="ddim", eta=1.0, generator=torch.Generator().manual_seed(4), **kw)
    torch.testing.assert_close(a, b, rtol=1e-7, atol=1e-7)
    c = diffusion.sample(model_fn, (3, 5, 2), sampler="ddim", eta=0.5, generator=torch.Generator().manual_seed(4), **kw)
    assert not torch.allclose(a, c, atol=1e-3)


def test_clip_bounds_pred_x0(diffusion):
    out = diffusion.sample(lambda x, t, c: torch.full_like(x, 5.0), (2, 3, 2), steps=10, clip=1.0)
    torch.testing.assert_close(out, torch.ones(2, 3, 2), rtol=0, atol=1e-5)


# ------------------------------------------------------------------ guidance


class _Toy:
    """Counts calls; output 0.5 x + condition (or a null value when dropped) + t / 1000."""

    def __init__(self):
        self.cond_calls = 0
        self.uncond_calls = 0

    def __call__(self, x, t, cond, drop_mask=None):
        dropped = drop_mask is not None and bool(drop_mask["audio"].all())
        if drop_mask is not None:
            assert drop_mask["audio"].dtype == torch.bool and drop_mask["audio"].shape == (x.shape[0],)
        if dropped:
            self.uncond_calls += 1
            c = torch.full_like(x, -0.3)
        else:
            self.cond_calls += 1
            c = cond["audio"]
        return 0.5 * x + c + t.view(-1, 1, 1).to(x.dtype) / 1000.0


def test_guidance_scale_one_makes_no_unconditional_call(diffusion):
    toy = _Toy()
    cond = {"audio": torch.ones(2, 4, 3)}
    diffusion.sample(toy, (2, 4, 3), cond=cond, steps=10, guidance=1.0)
    assert toy.uncond_calls == 0 and toy.cond_calls == 10


def test_guidance_combines_outputs(diffusion):
    toy = _Toy()
    cond = {"audio": torch.full((2, 4, 3), 0.7)}
    x = torch.randn(2, 4, 3)
    t = torch.tensor([10, 10])
    s = 2.5
    out = guided(toy, s)(x, t, cond)
    c = 0.5 * x + 0.7 + 0.01
    u = 0.5 * x - 0.3 + 0.01
    torch.testing.assert_close(out, u + s * (c - u))
    assert toy.uncond_calls == 1 and toy.cond_calls == 1

    # inside the sampler: the same as sampling a model that returns the combination directly
    toy2 = _Toy()
    a = diffusion.sample(toy2, (2, 4, 3), cond=cond, steps=8, guidance=s, generator=torch.Generator().manual_seed(0))
    assert toy2.uncond_calls == 8 and toy2.cond_calls == 8

    def combined(x, t, cond):
        tt = t.view(-1, 1, 1).to(x.dtype) / 1000.0
        cc, uu = 0.5 * x + cond["audio"] + tt, 0.5 * x - 0.3 + tt
        return uu + s * (cc - uu)

    b = diffusion.sample(combined, (2, 4, 3), cond=cond, steps=8, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(a, b)


def test_guidance_learned_range_keeps_conditional_variance():
    def fn(x, t, cond, drop_mask=None):
        pred = torch.zeros_like(x) if drop_mask is not None else torch.ones_like(x)
        v = torch.full_like(x, -0.5) if drop_mask is not None else torch.full_like(x, 0.5)
        return torch.cat([pred, v], dim=-1)

    out = guided(fn, 3.0, learned_range=True)(torch.zeros(2, 3, 4), torch.tensor([1, 1]), {"audio": None})
    torch.testing.assert_close(out[..., :4], torch.full((2, 3, 4), 3.0))
    torch.testing.assert_close(out[..., 4:], torch.full((2, 3, 4), 0.5))


def test_guidance_only_over_conditions_trained_to_be_dropped():
    release = {"audio": 0.1, "ssl": 0.0, "genre": 0.0}
    assert trained_null_conditions(release) == ("audio",)  # SSL and genre were never nulled
    assert trained_null_conditions({"audio": 0.25, "ssl": 0.0, "genre": 0.0}, together=True) == ("audio", "ssl", "genre")
    assert trained_null_conditions({"audio": 0.0, "ssl": 0.2, "genre": 0.0}, together=True) == ()  # drawn at audio's p
    assert guidance_conditions(2.0, release) == ("audio",)
    never = {"audio": 0.0, "ssl": 0.0, "genre": 0.0}
    assert guidance_conditions(1.0, never) == ()  # no guidance, no unconditional pass: fine
    for scale in (0.0, 2.0):
        with pytest.raises(ValueError, match=r"never trained.*diffusion\.cond_drop\.audio"):
            guidance_conditions(scale, never)
    # diffusion.guidance_drop: a subset of the trained ones, in CONDITIONS order
    both = {"audio": 0.1, "ssl": 0.25, "genre": 0.0}
    assert guidance_conditions(2.5, both) == ("audio", "ssl")
    assert guidance_conditions(2.5, both, only=["ssl"]) == ("ssl",)
    assert guidance_conditions(2.5, both, only=["ssl", "audio"]) == ("audio", "ssl")
    with pytest.raises(ValueError, match=r"guidance_drop=\['genre'\].*genre never was"):
        guidance_conditions(2.5, both, only=["genre"])  # never dropped in training
    with pytest.raises(ValueError, match=r"guidance_drop=\['pose'\].*pose never was"):
        guidance_conditions(2.5, both, only=["pose"])
    with pytest.raises(ValueError, match="name at least one"):
        guidance_conditions(2.5, both, only=[])


# ------------------------------------------------------------------ condition dropout, timesteps


def test_condition_dropout_masks():
    probs = {"audio": 0.1, "ssl": 0.3, "genre": 0.0, "all": 1.0}
    n = 200_000
    m = condition_dropout_masks(n, probs, generator=torch.Generator().manual_seed(0))
    assert set(m) == set(probs)
    for k, p in probs.items():
        assert m[k].dtype == torch.bool and m[k].shape == (n,)
        assert abs(m[k].float().mean().item() - p) < 4 * math.sqrt(p * (1 - p) / n) + 1e-9
    assert not m["genre"].any() and m["all"].all()
    # independent across conditions
    joint = (m["audio"] & m["ssl"]).float().mean().item()
    assert abs(joint - 0.03) < 0.003
    again = condition_dropout_masks(n, probs, generator=torch.Generator().manual_seed(0))
    other = condition_dropout_masks(n, probs, generator=torch.Generator().manual_seed(1))
    assert all(torch.equal(m[k], again[k]) for k in probs)
    assert not torch.equal(m["audio"], other["audio"])
    with pytest.raises(ValueError):
        condition_dropout_masks(4, {"audio": 1.5})


def test_sample_timesteps():
    t = sample_timesteps(100_000, T, generator=torch.Generator().manual_seed(0))
    assert t.dtype == torch.long and int(t.min()) == 0 and int(t.max()) == T - 1
    assert abs(t.float().mean().item() - (T - 1) / 2) < 5
    assert torch.equal(t, sample_timesteps(100_000, T, generator=torch.Generator().manual_seed(0)))


# ------------------------------------------------------------------ learned variance and the VLB


def test_learned_range_endpoints():
    d = GaussianDiffusion(cosine_betas(T), variance="learned_range")
    xt = torch.randn(4, 5, 3, dtype=torch.float64)
    t = torch.tensor([0, 1, 300, 999])
    pred = torch.randn(4, 5, 3, dtype=torch.float64)
    hi = d.p_mean_variance(torch.cat([pred, torch.ones_like(pred)], -1), xt, t)
    lo = d.p_mean_variance(torch.cat([pred, -torch.ones_like(pred)], -1), xt, t)
    mid = d.p_mean_variance(torch.cat([pred, torch.zeros_like(pred)], -1), xt, t)
    log_beta = np.log(cosine_betas(T)[t.numpy()])
    log_tilde = d.posterior_log_variance_clipped[t.numpy()]
    np.testing.assert_allclose(hi.log_var[:, 0, 0].numpy(), log_beta, rtol=1e-12)
    np.testing.assert_allclose(lo.log_var[:, 0, 0].numpy(), log_tilde, rtol=1e-12)
    np.testing.assert_allclose(mid.log_var[:, 0, 0].numpy(), 0.5 * (log_beta + log_tilde), rtol=1e-12)
    torch.testing.assert_close(hi.var, torch.exp(hi.log_var))
    assert torch.equal(hi.pred_x0, pred) and torch.equal(hi.mean, lo.mean)


def test_vlb_is_zero_at_the_true_posterior_and_positive_elsewhere():
    d = GaussianDiffusion(cosine_betas(T), variance="learned_range")
    g = torch.Generator().manual_seed(0)
    x0 = torch.randn(4, 6, 3, generator=g, dtype=torch.float64)
    t = torch.tensor([1, 5, 500, 999])
    xt = d.q_sample(x0, t, generator=g)
    # true x0 and v = -1 (log var = log beta~, exact for t >= 1): model posterior == true posterior
    exact = torch.cat([x0, -torch.ones_like(x0)], -1)
    vlb = d.vlb_terms(exact, x0, xt, t)
    assert vlb.shape == (4,)
    assert vlb.abs().max().item() < 1e-9
    wrong_var = d.vlb_terms(torch.cat([x0, torch.ones_like(x0)], -1), x0, xt, t)
    wrong_mean = d.vlb_terms(torch.cat([x0 + 0.1, -torch.ones_like(x0)], -1), x0, xt, t)
    # (at t = 999, beta~ == beta to within 1e-9, so there the variance choice does not matter)
    assert (wrong_var[:3] > 1e-6).all() and (wrong_mean > 0).all()
    nats = d.vlb_terms(torch.cat([x0 + 0.1, -torch.ones_like(x0)], -1), x0, xt, t, units="nats")
    torch.testing.assert_close(nats, wrong_mean * math.log(2))
    # t = 0: the continuous Gaussian NLL of x0 under the model's N(mean, var)
    t0 = torch.zeros(4, dtype=torch.long)
    xt0 = d.q_sample(x0, t0, generator=g)
    out = torch.cat([x0, torch.zeros_like(x0)], -1)
    pm = d.p_mean_variance(out, xt0, t0)
    nll = 0.5 * (math.log(2 * math.pi) + pm.log_var + (x0 - pm.mean) ** 2 / pm.var)
    torch.testing.assert_close(d.vlb_terms(out, x0, xt0, t0, units="nats"), nll.mean(dim=(1, 2)))


def test_vlb_detach_mean_trains_only_the_variance():
    d = GaussianDiffusion(cosine_betas(T), variance="learned_range")
    x0 = torch.randn(2, 4, 3)
    t = torch.tensor([10, 20])
    xt = d.q_sample(x0, t)
    out = torch.cat([x0 + 0.3, torch.zeros_like(x0)], -1).requires_grad_(True)
    d.vlb_terms(out, x0, xt, t).sum().backward()
    assert out.grad[..., :3].abs().max() == 0 and out.grad[..., 3:].abs().max() > 0


# ------------------------------------------------------------------ inpainting


def test_inpaint_callback(diffusion):
    values = torch.full((2, 10, 3), 0.8)
    mask = torch.zeros(2, 10, 3, dtype=torch.bool)
    mask[:, :4] = True
    seen: list[tuple[int, int]] = []
    inp = Inpaint(diffusion, mask, values, generator=torch.Generator().manual_seed(0))

    def callback(x, i, t):
        seen.append((i, int(t[0])))
        return inp(x, i, t)

    def model_fn(x, t, cond):  # a denoiser that keeps whatever the frames say, scaled back
        return x / math.sqrt(diffusion.alphas_cumprod[int(t[0])])

    out = diffusion.sample(model_fn, (2, 10, 3), steps=5, step_callback=callback, generator=torch.Generator().manual_seed(1))
    assert seen == [(4, 999), (3, 749), (2, 500), (1, 250), (0, 0), (-1, -1)]
    assert torch.equal(out[:, :4], values[:, :4])
    assert not torch.allclose(out[:, 4:], values[:, 4:])
    # soft cues only while t >= t_min: the final output is not pinned
    soft = Inpaint(diffusion, mask, values, t_min=251)
    x = torch.zeros(2, 10, 3)
    assert soft(x, 0, torch.tensor([0, 0])) is None
    assert soft(x, 2, torch.tensor([500, 500])) is not None
    with pytest.raises(ValueError):
        Inpaint(diffusion.respaced(4), mask, values)(x, 0, torch.tensor([7, 7]))
