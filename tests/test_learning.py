"""The learning stack: gradients against finite differences, adaptation on a tiny fleet, EM, checkpoints."""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from armfleet.checkpoint import load_checkpoint, save_checkpoint
from armfleet.data import GenerateConfig, TargetConfig, generate
from armfleet.errors import ConfigError, FileFormatError
from armfleet.meta import METHODS, MethodConfig, Support, TrainConfig, adapt_samples, init, meta_train, meta_train_runs
from armfleet.meta import OracleConfig, best_sample, predict, run_params, task_loss, train_oracle
from armfleet.models import N_PARAMS, decode, init_decoder, train_vae, trajectory_loss
from armfleet.policy import PolicyConfig, init_policy, train_em
from armfleet.policy.reference import reference_data


@pytest.fixture
def x64():
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", False)


def _support(key, k=5, dtype=jnp.float64):
    ka, kt = jax.random.split(key)
    return Support(jax.random.normal(ka, (k, 6), dtype), jax.random.normal(kt, (k, 98), dtype))


def _direction(tree, seed):
    """A random direction shaped like ``tree`` for a finite-difference check, drawn by NumPy (jax.random.normal
    compiles one program per parameter shape)."""
    rng = np.random.default_rng(seed)
    return jax.tree_util.tree_map(lambda a: jnp.asarray(rng.normal(size=a.shape), a.dtype), tree)


def test_decoder_has_the_papers_938_parameters():
    assert N_PARAMS == 938 == init_decoder(jax.random.PRNGKey(0)).size


def test_inner_gradient_matches_finite_differences(x64):
    support = _support(jax.random.PRNGKey(1))
    phi = init_decoder(jax.random.PRNGKey(2)).astype(jnp.float64)
    grad = jax.grad(trajectory_loss)(phi, support.alpha, support.tau)
    for i in range(5):
        v = jax.random.normal(jax.random.PRNGKey(10 + i), phi.shape, jnp.float64)
        h = 1e-6
        loss = partial(trajectory_loss, alpha=support.alpha, tau=support.tau)
        fd = (loss(phi + h * v) - loss(phi - h * v)) / (2 * h)
        assert float(jnp.dot(grad, v)) == pytest.approx(float(fd), rel=1e-6, abs=1e-9)


def test_meta_gradient_is_second_order_and_matches_finite_differences(x64):
    support, query = _support(jax.random.PRNGKey(3)), _support(jax.random.PRNGKey(4), k=20)
    weight = jnp.ones(20, jnp.float64)
    key = jax.random.PRNGKey(5)
    exact, first = MethodConfig(method="ours"), MethodConfig(method="ours", first_order=True)
    params = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), init(jax.random.PRNGKey(6), exact))
    params["inner_lr"] = jnp.asarray(0.5, jnp.float64)

    @partial(jax.jit, static_argnums=1)  # jitted: the same maths, one program instead of op-by-op dispatch
    def loss(p, cfg):
        return task_loss(p, support, query, weight, key, cfg, 5e-3)

    grad = jax.jit(jax.grad(loss), static_argnums=1)(params, exact)
    grad_first = jax.jit(jax.grad(loss), static_argnums=1)(params, first)
    direction = _direction(params, 7)
    dot = lambda a, b: sum(jnp.vdot(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))  # noqa: E731
    h = 1e-8  # small enough not to cross a ReLU kink of the 480 hidden units (1e-6 does: 0.4% off, measured)
    plus = jax.tree_util.tree_map(lambda p, d: p + h * d, params, direction)
    minus = jax.tree_util.tree_map(lambda p, d: p - h * d, params, direction)
    fd = (loss(plus, exact) - loss(minus, exact)) / (2 * h)
    assert float(dot(grad, direction)) == pytest.approx(float(fd), rel=1e-5)
    gap = abs(float(dot(grad, direction) - dot(grad_first, direction)))
    assert gap > 1e-3 * abs(float(fd)), "the meta-gradient equals its first-order approximation"


@pytest.fixture(scope="module")
def tiny_fleet():
    ds = generate(GenerateConfig(platforms=("yumi", "panda"), per_platform=12, targets=TargetConfig(count=80),
                                 seed=1))
    ref = reference_data(ds.targets, platform="yumi")
    vae = train_vae(ref.tau, key=jax.random.PRNGKey(0))
    from armfleet.meta import task_data

    data, _ = task_data(ds, vae, ref)
    return ds, ref, vae, data


def test_adapted_decoders_beat_unadapted_ones(tiny_fleet):
    ds, ref, vae, data = tiny_fleet
    train = np.r_[0:10, 12:22]
    test = np.r_[10:12, 22:24]
    cfg = MethodConfig(method="ours")
    # end_weight 0: the paper's loss (Eq. 4), whose adaptation this test measures in trajectory space
    params = meta_train(cfg, TrainConfig(epochs=400, meta_batch=10, learning_rate=1e-3, end_weight=0.0), data, train,
                        key=jax.random.PRNGKey(0))
    before, after, reference, oracles, chosen = [], [], [], [], []
    for r in test:
        idx = np.flatnonzero(ds.valid[r])
        s, q = idx[:5], idx[5:]
        sup = Support(jnp.asarray(data.alpha[r, s], jnp.float32), jnp.asarray(data.tau[r, s], jnp.float32))
        qa, qt = jnp.asarray(data.alpha[r, q], jnp.float32), jnp.asarray(data.tau[r, q], jnp.float32)
        states, losses = adapt_samples(params, sup, jax.random.PRNGKey(1), cfg)
        after.append(float(jnp.mean(jax.vmap(lambda st: trajectory_loss(st, qa, qt))(states))))
        unadapted, _ = adapt_samples(params, sup, jax.random.PRNGKey(1), MethodConfig(method="avi"))
        before.append(float(jnp.mean(jax.vmap(lambda st: trajectory_loss(st, qa, qt))(unadapted))))
        reference.append(float(trajectory_loss(vae["decoder"], qa, qt)))
        oracle = train_oracle(data.alpha[r], data.tau[r], data.valid[r], key=jax.random.PRNGKey(2),
                              cfg=OracleConfig(steps=1500, end_weight=0.0))
        oracles.append(float(trajectory_loss(oracle, qa, qt)))
        best = best_sample(states, losses)
        chosen.append(float(trajectory_loss(best, qa, qt)))
    assert np.mean(after) < np.mean(before)
    assert np.mean(after) < np.mean(reference)
    assert np.mean(oracles) < np.mean(reference)  # the oracle is a real upper reference
    assert np.mean(chosen) <= np.max(after)


#: the chunk test's trainings: two runs of 19 robots, meta-batch 1, 10 query trajectories (ids, config)
CHUNK_RUNS = (np.stack([np.arange(19), np.arange(3, 22)]), TrainConfig(epochs=2, meta_batch=1, query=10))


def test_every_method_trains_and_predicts(tiny_fleet):
    """Every method meta-trains (two runs) and adapts and predicts from its second run. Its trainings are the
    chunk test's (ours' and MAML's step programs are compiled once between the two tests), blr's the blr and
    sizes tests' (ours' step and blr's calibration likewise): where each had its own, MAML's was one more step
    program to compile (about 7 s of compile CPU, benchmarks/suite_compile.py)."""
    _, _, _, data = tiny_fleet
    for method in METHODS:
        cfg = MethodConfig(method=method)
        if method == "blr":
            params = meta_train(cfg, TrainConfig(epochs=3, meta_batch=4, learning_rate=1e-3), data, np.arange(8),
                                key=jax.random.PRNGKey(0))
        else:
            ids, tcfg = CHUNK_RUNS
            params = run_params(meta_train_runs(cfg, tcfg, data, ids, keys=jax.random.split(jax.random.PRNGKey(0))), 1)
        sup = Support(jnp.asarray(data.alpha[0, :5], jnp.float32), jnp.asarray(data.tau[0, :5], jnp.float32))
        states, losses = adapt_samples(params, sup, jax.random.PRNGKey(1), cfg)
        pred = predict(params, states[0], sup.alpha, cfg)
        assert pred.shape == (5, 98) and losses.shape == (20,) and np.all(np.isfinite(losses))


def test_blr_meta_trains_as_ours_then_fits_only_its_ratio_and_noise(tiny_fleet):
    """blr is ours' training bit for bit, then a calibration that moves only log_ratio and log_noise and lowers
    the calibration loss (the posterior mean's outer loss + the predictive NLL) on the training robots."""
    from armfleet.meta.train import _loss, query_size

    _, _, _, data = tiny_fleet
    tcfg, ids = TrainConfig(epochs=20, meta_batch=4, learning_rate=1e-3), np.arange(8)
    ours = meta_train(MethodConfig(method="ours"), tcfg, data, ids, key=jax.random.PRNGKey(0))
    cfg = MethodConfig(method="blr")
    blr = meta_train(cfg, tcfg, data, ids, key=jax.random.PRNGKey(0))
    for name, value in ours.items():
        jax.tree_util.tree_map(lambda x, y: np.testing.assert_array_equal(np.asarray(x), np.asarray(y),
                                                                          err_msg=name), blr[name], value)
    # so a run that trains ours gives blr that training (trained=) and only calibrates: the same bits as above
    shared = meta_train_runs(cfg, tcfg, data, ids[None], keys=jax.random.PRNGKey(0)[None],
                             trained=jax.tree_util.tree_map(lambda a: a[None], ours))
    jax.tree_util.tree_map(lambda x, y: np.testing.assert_array_equal(np.asarray(x)[0], np.asarray(y)), shared, blr)
    with pytest.raises(ConfigError, match="not trained as another method"):
        meta_train_runs(MethodConfig(method="maml"), tcfg, data, ids[None], keys=jax.random.PRNGKey(0)[None],
                        trained=jax.tree_util.tree_map(lambda a: a[None], ours))
    start = {**ours, "log_ratio": jnp.asarray(0.0, jnp.float32), "log_noise": jnp.full(98, -4.0, jnp.float32)}
    assert float(blr["log_ratio"]) != 0.0 and not np.allclose(np.asarray(blr["log_noise"]), -4.0)
    fdata = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), data)
    n_query = query_size(tcfg, fdata)
    # 64 meta-batches the calibration never saw: one batch's loss moves by more than the calibration's gain (the
    # paired difference's spread was 5-10 against a mean gain of 2-5, measured on two key sets), so 8 batches
    # could show either sign by chance (a CPU whose float bits differ gave +0.28 on 8 and -5.3 +- 1.3 on 64)
    keys = jax.random.split(jax.random.PRNGKey(7), 64)
    loss = jax.jit(jax.vmap(lambda p, k: _loss(p, k, fdata, jnp.asarray(ids), None, None, cfg, tcfg, n_query,
                                               calibrating=True), in_axes=(None, 0)))  # the unpadded draw
    before, after = np.asarray(loss(start, keys), np.float64), np.asarray(loss(blr, keys), np.float64)
    gain = before - after
    assert gain.mean() > 2 * gain.std(ddof=1) / np.sqrt(len(gain)), (gain.mean(), gain.std(ddof=1))


def test_em_raises_the_mean_reward(tiny_fleet):
    _, ref, vae, _ = tiny_fleet
    rewards = []
    box = (np.array(TargetConfig().center), np.array(TargetConfig().half_extents))
    policy = train_em(vae["decoder"], ref.robot, box, key=jax.random.PRNGKey(0), cfg=PolicyConfig(iterations=60),
                      log=lambda m: rewards.append(m["mean_reward_m"]))
    assert np.mean(rewards[-10:]) > np.mean(rewards[:10]) + 0.02
    # an iteration returns the policy with the types it was given (no weakly typed start): every iteration's
    # inputs are the first's, so its program compiles once (a weak log_std made it compile three times)
    start = init_policy(jax.random.PRNGKey(0))
    assert jax.tree_util.tree_map(jax.typeof, policy) == jax.tree_util.tree_map(jax.typeof, start)
    assert not any(jax.typeof(x).weak_type for x in jax.tree_util.tree_leaves(start))


def test_checkpoint_roundtrip_and_errors(tmp_path):
    cfg = MethodConfig(method="ours")
    params = init(jax.random.PRNGKey(3), cfg)
    save_checkpoint(tmp_path / "ck", params, kind="meta", config={"method": "ours"})
    back = load_checkpoint(tmp_path / "ck", init(jax.random.PRNGKey(0), cfg), kind="meta")
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(back)):
        assert np.asarray(a).dtype == b.dtype
        np.testing.assert_array_equal(np.asarray(a), b)
    with pytest.raises(FileFormatError, match="another architecture|lacks tensor"):
        load_checkpoint(tmp_path / "ck", init(jax.random.PRNGKey(0), MethodConfig(method="ours", hypernet=(8,))),
                        kind="meta")
    with pytest.raises(FileFormatError, match="expected 'vae'"):
        load_checkpoint(tmp_path / "ck", params, kind="vae")
    blob = (tmp_path / "ck" / "params.safetensors").read_bytes()
    (tmp_path / "ck" / "params.safetensors").write_bytes(blob[: len(blob) // 2])
    with pytest.raises(FileFormatError, match="corrupt"):
        load_checkpoint(tmp_path / "ck", params, kind="meta")
    (tmp_path / "ck" / "config.json").write_text('{"format": "armfleet-checkpoint", "format_version": 7}')
    with pytest.raises(FileFormatError, match="version 7"):
        load_checkpoint(tmp_path / "ck", params, kind="meta")
    assert not list(tmp_path.glob(".ck.*"))


def test_blr_posterior_is_ridge_regression_toward_the_prior(x64):
    """blr's closed form equals an independent solve of min ||H W - T||^2 + rho ||W - W0||^2 (the augmented
    least-squares system), and its gradients through the solve match finite differences."""
    from armfleet.meta import blr_posterior
    from armfleet.models.decoder import unflatten

    support = _support(jax.random.PRNGKey(11))
    phi = init_decoder(jax.random.PRNGKey(12)).astype(jnp.float64)
    log_ratio = jnp.asarray(0.3, jnp.float64)  # not weak: the jitted loss below compiles once
    theta, gram = blr_posterior(phi, support, log_ratio)
    w1, b1, w2, b2 = (np.asarray(a) for a in unflatten(phi))
    h = np.concatenate([np.maximum(np.asarray(support.alpha) @ w1 + b1, 0), np.ones((5, 1))], axis=1)
    rho = np.exp(0.3)
    w0 = np.concatenate([w2, b2[None]])
    lhs = np.concatenate([h, np.sqrt(rho) * np.eye(9)])
    rhs = np.concatenate([np.asarray(support.tau), np.sqrt(rho) * w0])
    expected = np.linalg.lstsq(lhs, rhs, rcond=None)[0]
    _, _, w2_post, b2_post = unflatten(theta)
    np.testing.assert_allclose(np.concatenate([w2_post, b2_post[None]]), expected, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(gram, lhs.T @ lhs, rtol=1e-12)
    np.testing.assert_array_equal(theta[:56], phi[:56])  # the first layer is the generated one

    @jax.jit  # the same maths, one program instead of op-by-op dispatch
    def loss(p):
        return trajectory_loss(blr_posterior(p["phi"], support, p["ratio"])[0], support.alpha, support.tau * 0.5)

    p = {"phi": phi, "ratio": log_ratio}
    grad = jax.jit(jax.grad(loss))(p)
    for i in range(3):
        v = jax.tree_util.tree_map(lambda a: jax.random.normal(jax.random.PRNGKey(20 + i), a.shape, a.dtype), p)
        step = 1e-7
        plus = jax.tree_util.tree_map(lambda a, b: a + step * b, p, v)
        minus = jax.tree_util.tree_map(lambda a, b: a - step * b, p, v)
        fd = (loss(plus) - loss(minus)) / (2 * step)
        dot = sum(float(jnp.vdot(g, d)) for g, d in zip(jax.tree.leaves(grad), jax.tree.leaves(v)))
        assert dot == pytest.approx(float(fd), rel=1e-5, abs=1e-9)


def test_blr_posterior_mean_keeps_float32_accuracy_at_the_weakest_ratio():
    """At blr's weakest ratio (RATIO_FLOOR, rho = 3e-4), with 4 demonstrations repeated to 5 as the encoder
    cycles them and each left out in turn as blr's ratio search leaves them out (_leave_one_out), the float32
    posterior predicts each left-out demonstration within 1e-4 (relative to its largest output) of the float64
    ridge solution. The bound is 29x the K x K form's largest error on these draws (3.4e-6, measured); the 9 x 9
    form G^{-1} (rho W0 + H^T T), whose condition number grows as 1 / rho, missed by 7e-4 to 1.3e-2 on them."""
    from armfleet.meta.methods import RATIO_FLOOR, _leave_one_out
    from armfleet.models.decoder import unflatten

    rng = np.random.default_rng(0)
    cycle = np.arange(5) % 4
    for trial in range(4):
        alpha, tau = rng.normal(size=(4, 6))[cycle], rng.normal(size=(4, 98))[cycle]
        phi = 3 * rng.normal(size=N_PARAMS) / np.sqrt(8)  # a decoder with features of several units
        support = Support(jnp.asarray(alpha, jnp.float32), jnp.asarray(tau, jnp.float32))
        thetas, _ = jax.jit(_leave_one_out)(jnp.asarray(phi, jnp.float32), support, jnp.float32(RATIO_FLOOR))
        w1, b1, w2, b2 = unflatten(phi)
        h = np.concatenate([np.maximum(alpha @ w1 + b1, 0), np.ones((5, 1))], axis=1)
        w0, rho = np.concatenate([w2, b2[None]]), np.exp(RATIO_FLOOR)
        for i in range(5):
            h_i = h * (np.arange(5) != i)[:, None]
            m = np.linalg.solve(rho * np.eye(9) + h_i.T @ h_i, rho * w0 + h_i.T @ tau)
            expected = h[i] @ m
            got = np.asarray(decode(thetas[i], support.alpha[i]), np.float64)
            assert np.max(np.abs(got - expected)) < 1e-4 * np.max(np.abs(expected)), (trial, i)


def test_blr_samples_have_the_posterior_covariance_and_the_nll_trains_only_the_noise(x64):
    """Draws of blr_sample have mean M and covariance sigma_j^2 G^{-1} (4000 draws: the tolerance is about 6
    standard errors of the estimates); the predictive NLL has zero gradient in everything but the noise scales,
    and its minimiser over a shared noise scale is the mean of r^2 / (1 + h G^-1 h^T) (the closed form)."""
    from armfleet.meta import blr_posterior, blr_predictive_nll, blr_sample
    from armfleet.models.decoder import unflatten

    support = _support(jax.random.PRNGKey(11))
    query = _support(jax.random.PRNGKey(13))
    phi = init_decoder(jax.random.PRNGKey(12)).astype(jnp.float64)
    theta, gram = blr_posterior(phi, support, jnp.asarray(0.3))
    log_noise = jnp.linspace(-3.0, -1.0, 98)
    draws = jax.vmap(lambda k: blr_sample(theta, gram, log_noise, k))(jax.random.split(jax.random.PRNGKey(5), 4000))
    w = np.asarray(jax.vmap(lambda d: jnp.concatenate([unflatten(d)[2], unflatten(d)[3][None]]))(draws))
    m = np.asarray(jnp.concatenate([unflatten(theta)[2], unflatten(theta)[3][None]]))
    cov = np.linalg.inv(np.asarray(gram))
    for j in (0, 50, 97):
        sigma2 = float(np.exp(log_noise[j]))
        emp = np.cov(w[:, :, j].T)
        scale = sigma2 * np.sqrt(np.outer(np.diag(cov), np.diag(cov)))
        assert np.max(np.abs(emp - sigma2 * cov) / scale) < 6 * np.sqrt(2 / 4000) * 2
        assert np.max(np.abs(w[:, :, j].mean(0) - m[:, j]) / np.sqrt(sigma2 * np.diag(cov))) < 6 / np.sqrt(4000)
    np.testing.assert_array_equal(np.asarray(draws[:, :56]), np.broadcast_to(np.asarray(theta[:56]), (4000, 56)))

    weight = jnp.ones(5)
    grads = jax.grad(blr_predictive_nll, argnums=(0, 1, 2))(theta, gram, log_noise, support, query, weight)
    assert float(jnp.abs(grads[0]).max()) == 0 and float(jnp.abs(grads[1]).max()) == 0
    assert float(jnp.abs(grads[2]).max()) > 0
    h = np.concatenate([np.maximum(np.asarray(query.alpha) @ np.asarray(unflatten(theta)[0]) +
                                   np.asarray(unflatten(theta)[1]), 0), np.ones((5, 1))], axis=1)
    lev = np.einsum("ki,ij,kj->k", h, cov, h)
    r2 = (np.asarray(decode(theta, query.alpha)) - np.asarray(query.tau)) ** 2
    best = np.log(np.mean(r2 / (1 + lev)[:, None]))
    nll = lambda s: float(blr_predictive_nll(theta, gram, jnp.full(98, s), support, query, weight))  # noqa: E731
    assert nll(best) < min(nll(best - 0.05), nll(best + 0.05))


def test_blr_noise_scale_is_the_prior_residuals_quadratic_form_and_about_one_under_the_model(x64):
    """kappa from the posterior mean equals sum_j r_j^T C^-1 r_j / sigma_j^2 / (98 K) computed from the prior's
    residuals r = T - H W0 directly (the push-through identity of its docstring); and for targets drawn from the
    model itself (T_j ~ N(H W0_j, sigma_j^2 C)) its mean over 400 draws is 1 (tolerance 0.05: its standard
    error is about 0.003 here, 98 x 5 targets a draw)."""
    from armfleet.meta import blr_noise_scale, blr_posterior
    from armfleet.models.decoder import unflatten

    support = _support(jax.random.PRNGKey(11))
    phi = init_decoder(jax.random.PRNGKey(12)).astype(jnp.float64)
    log_ratio, log_noise = jnp.asarray(0.3), jnp.linspace(-3.0, -1.0, 98)
    w1, b1, w2, b2 = (np.asarray(a) for a in unflatten(phi))
    h = np.concatenate([np.maximum(np.asarray(support.alpha) @ w1 + b1, 0), np.ones((5, 1))], axis=1)
    c = np.eye(5) + h @ h.T / np.exp(0.3)
    prior_mean = h @ np.concatenate([w2, b2[None]])

    def direct(tau):
        r = tau - prior_mean
        return np.sum(np.einsum("kj,kl,lj->j", r, np.linalg.inv(c), r) / np.exp(np.asarray(log_noise))) / (98 * 5)

    @jax.jit  # the same maths, one program for the 401 evaluations below
    def _kappa(tau):
        s = Support(support.alpha, tau)
        return blr_noise_scale(blr_posterior(phi, s, log_ratio)[0], s, log_ratio, log_noise)

    def kappa(tau):
        return float(_kappa(jnp.asarray(tau)))

    np.testing.assert_allclose(kappa(np.asarray(support.tau)), direct(np.asarray(support.tau)), rtol=1e-9)
    rng = np.random.default_rng(0)
    chol = np.linalg.cholesky(c)
    draws = [prior_mean + chol @ rng.normal(size=(5, 98)) * np.exp(0.5 * np.asarray(log_noise)) for _ in range(400)]
    assert abs(np.mean([kappa(t) for t in draws]) - 1.0) < 0.05


def _nominal64(robot):
    from armfleet.meta import Nominal
    from armfleet.models.normalize import scales

    home, half = scales(robot)
    kin = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), robot.kin_params())
    return Nominal(kin, jnp.asarray(home), jnp.asarray(half))


def test_blr_leave_one_out_is_the_posterior_without_each_demonstration(x64):
    """blr_loo_miss equals, computed independently, the mean over the 5 demonstrations of the distance between
    the tool points (the robot's float64 NumPy FK) of the demonstrated last command and of the one predicted by the
    posterior of the other 4; blr_loo_noise_scale equals its own formula from those 4-demonstration posteriors,
    and for targets drawn from the model (T_j ~ N(H W0_j, sigma_j^2 C)) its mean over 400 draws is 1 (each left-out
    residual then has exactly the predictive variance; tolerance 0.05, the standard error is about 0.005)."""
    from armfleet.meta import blr_loo_miss, blr_loo_noise_scale, blr_posterior
    from armfleet.models.decoder import unflatten
    from armfleet.models.normalize import denormalize
    from armfleet.robots.platforms import load

    robot = load("panda")
    support = _support(jax.random.PRNGKey(11))._replace(nominal=_nominal64(robot))
    phi = init_decoder(jax.random.PRNGKey(12)).astype(jnp.float64)
    log_ratio, log_noise = jnp.asarray(0.3), jnp.linspace(-3.0, -1.0, 98)
    alpha, tau = np.asarray(support.alpha), np.asarray(support.tau)
    w1, b1, w2, b2 = (np.asarray(a) for a in unflatten(phi))
    feats = lambda a: np.concatenate([np.maximum(a @ w1 + b1, 0), np.ones((len(a), 1))], axis=1)  # noqa: E731
    misses, z2 = [], []
    for i in range(5):
        keep = np.arange(5) != i
        theta, gram = blr_posterior(phi, Support(jnp.asarray(alpha[keep]), jnp.asarray(tau[keep])), log_ratio)
        pred = np.asarray(decode(theta, jnp.asarray(alpha[i])))
        q_pred, q_demo = denormalize(robot, pred[None])[0, -1], denormalize(robot, tau[i][None])[0, -1]
        misses.append(np.linalg.norm(robot.fk(q_pred) - robot.fk(q_demo)))
        h = feats(alpha[i][None])[0]
        lev = h @ np.linalg.solve(np.asarray(gram), h)
        z2.append(np.mean((pred - tau[i]) ** 2 / (np.exp(np.asarray(log_noise)) * (1 + lev))))
    assert float(blr_loo_miss(phi, support, log_ratio)) == pytest.approx(np.mean(misses), rel=1e-9)
    assert float(blr_loo_noise_scale(phi, support, log_ratio, log_noise)) == pytest.approx(np.mean(z2), rel=1e-9)

    h = feats(alpha)
    c = np.eye(5) + h @ h.T / np.exp(0.3)
    prior_mean = h @ np.concatenate([w2, b2[None]])
    chol = np.linalg.cholesky(c)
    kappa = jax.jit(lambda t: blr_loo_noise_scale(phi, Support(support.alpha, t), log_ratio, log_noise))
    rng = np.random.default_rng(0)
    draws = [prior_mean + chol @ rng.normal(size=(5, 98)) * np.exp(0.5 * np.asarray(log_noise)) for _ in range(400)]
    assert abs(np.mean([float(kappa(jnp.asarray(t))) for t in draws]) - 1.0) < 0.05


def test_blr_task_ratio_searches_down_from_the_calibrated_one(x64):
    """Without the robot's description the calibrated ratio is used; with it, the ratio is the grid value (from
    the calibrated one down, floored) of least leave-one-out miss: where the demonstrations are the prior
    decoder's own, every ratio leaves the decoder as it is; where they come from a decoder whose last layer is
    perturbed (the prior is near the truth but off), a ratio below the calibrated one."""
    from armfleet.meta import blr_loo_miss, blr_posterior, blr_task_ratio
    from armfleet.meta.methods import RATIO_FLOOR, RATIO_STEP, RATIO_STEPS
    from armfleet.robots.platforms import load

    phi = init_decoder(jax.random.PRNGKey(12)).astype(jnp.float64)
    alpha = jax.random.normal(jax.random.PRNGKey(3), (5, 6), jnp.float64)
    nominal = _nominal64(load("panda"))
    params = {"log_ratio": jnp.asarray(0.3)}
    own = Support(alpha, decode(phi, alpha))
    assert float(blr_task_ratio(params, phi, own)) == 0.3
    # the prior decoder's own demonstrations: whatever ratio is chosen, the posterior mean is the prior decoder
    chosen = blr_task_ratio(params, phi, own._replace(nominal=nominal))
    assert RATIO_FLOOR <= float(chosen) <= 0.3
    np.testing.assert_allclose(blr_posterior(phi, own, chosen)[0], phi, atol=1e-9)
    other = phi.at[56:].add(0.3 * jax.random.normal(jax.random.PRNGKey(14), (N_PARAMS - 56,), jnp.float64))
    wrong = Support(alpha, decode(other, alpha), nominal)
    strong = {"log_ratio": jnp.asarray(4.0)}  # a prior 55 times the noise precision, centred on the wrong decoder
    chosen = float(blr_task_ratio(strong, phi, wrong))
    grid = np.maximum(4.0 - RATIO_STEP * np.arange(RATIO_STEPS), RATIO_FLOOR)
    loo_miss = jax.jit(blr_loo_miss)  # the same maths, one program for the grid's 10 evaluations
    misses = [float(loo_miss(phi, wrong, jnp.asarray(g))) for g in grid]
    assert chosen == pytest.approx(grid[int(np.argmin(misses))]) and RATIO_FLOOR <= chosen < 4.0
    assert min(misses) < misses[0]  # the calibrated ratio would miss by more


def test_end_loss_is_the_squared_task_space_miss_and_its_meta_gradient_matches_fd(x64):
    """The task-space term equals ||FK(last command) - end||^2 / END_SCALE^2 computed independently (the robot's
    float64 NumPy FK), and the outer loss with it has a meta-gradient matching finite differences."""
    from armfleet.meta import EndTarget
    from armfleet.meta.methods import END_SCALE, end_loss
    from armfleet.models.normalize import denormalize, scales
    from armfleet.robots import make_fleet

    robot = make_fleet(("panda",), 2, seed=3)[1]
    home, half = scales(robot)
    kin = jax.tree_util.tree_map(jnp.asarray, robot.kin_params(np.float64))
    pred = 0.3 * jax.random.normal(jax.random.PRNGKey(1), (7, 98), jnp.float64)
    ends = robot.fk(np.zeros((7, 7)) + robot.home) + 0.01
    target = EndTarget(kin, jnp.asarray(home), jnp.asarray(half), jnp.asarray(ends))
    weight = jnp.asarray([1, 1, 1, 1, 1, 0, 1], jnp.float64)
    q = denormalize(robot, np.asarray(pred))[:, -1]
    miss = np.sum((robot.fk(q) - ends) ** 2, axis=-1) / END_SCALE**2
    expected = np.sum(miss * np.asarray(weight)) / 6
    assert float(end_loss(pred, weight, target)) == pytest.approx(expected, rel=1e-10)

    support, query = _support(jax.random.PRNGKey(3)), _support(jax.random.PRNGKey(4), k=7)
    cfg = MethodConfig(method="ours")
    params = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), init(jax.random.PRNGKey(6), cfg))

    @jax.jit  # the same maths, one program instead of op-by-op dispatch
    def loss(p):
        return task_loss(p, support, query, weight, jax.random.PRNGKey(5), cfg, 5e-3, target, 1.0)

    grad = jax.jit(jax.grad(loss))(params)
    direction = _direction(params, 7)
    h = 1e-8
    plus = jax.tree_util.tree_map(lambda p, d: p + h * d, params, direction)
    minus = jax.tree_util.tree_map(lambda p, d: p - h * d, params, direction)
    fd = (loss(plus) - loss(minus)) / (2 * h)
    dot = sum(jnp.vdot(x, y) for x, y in zip(jax.tree.leaves(grad), jax.tree.leaves(direction)))
    assert float(dot) == pytest.approx(float(fd), rel=1e-5)
    without = jax.jit(lambda p: task_loss(p, support, query, weight, jax.random.PRNGKey(5), cfg, 5e-3))
    assert float(loss(params)) > float(without(params))


def test_end_loss_on_keypoints_sees_the_tool_axis_that_the_tool_point_misses(x64):
    """With keypoints (the last joint's origin and the tool point, as the picking experiment uses), the term is
    the sum of both squared misses / END_SCALE^2 (keypoints checked against the robot's float64 NumPy chain);
    a target whose tool point is met but whose last joint's origin is 1 cm off (what a tilted tool does) costs
    nothing with the tool point alone and (1 cm / END_SCALE)^2 with both."""
    from armfleet.meta import EndTarget
    from armfleet.meta.methods import END_SCALE, end_keypoints, end_loss
    from armfleet.models.normalize import denormalize, scales
    from armfleet.robots import make_fleet

    robot = make_fleet(("yumi",), 2, seed=4)[1]
    home, half = scales(robot)
    kin = jax.tree_util.tree_map(jnp.asarray, robot.kin_params(np.float64))
    pred = 0.3 * jax.random.normal(jax.random.PRNGKey(2), (6, 98), jnp.float64)
    q = denormalize(robot, np.asarray(pred))[:, -1]
    points = end_keypoints(robot, q)
    assert points.shape == (6, 2, 3)
    np.testing.assert_allclose(points[:, 1], robot.fk(q), atol=1e-12)
    np.testing.assert_allclose(points[:, 0], robot.joint_positions(q)[:, -2], atol=1e-12)
    weight = jnp.ones(6, jnp.float64)
    # a tilt: the last joint's origin displaced by 1 cm, the tool point kept
    shifted = points.copy()
    shifted[:, 0] += np.array([0.01, 0.0, 0.0])
    both = EndTarget(kin, jnp.asarray(home), jnp.asarray(half), jnp.asarray(shifted))
    tool = EndTarget(kin, jnp.asarray(home), jnp.asarray(half), jnp.asarray(shifted[:, 1]))
    assert float(end_loss(pred, weight, tool)) == pytest.approx(0.0, abs=1e-12)
    assert float(end_loss(pred, weight, both)) == pytest.approx(0.01**2 / END_SCALE**2, rel=1e-9)


def test_end_loss_on_the_last_commands_is_the_mean_keypoint_miss_over_them(x64):
    """The path form (targets (Q, S, P, 3), as the picking experiment's end_steps > 1 builds them): the mean over
    the last S commands of the keypoints' squared misses / END_SCALE^2, against the robot's float64 NumPy chain;
    a miss on an earlier command of the S counts, one before them does not."""
    from armfleet.meta import EndTarget
    from armfleet.meta.methods import END_SCALE, end_keypoints, end_loss
    from armfleet.models.normalize import denormalize, scales
    from armfleet.robots import make_fleet

    robot = make_fleet(("yumi",), 2, seed=5)[0]
    home, half = scales(robot)
    kin = jax.tree_util.tree_map(jnp.asarray, robot.kin_params(np.float64))
    pred = 0.3 * jax.random.normal(jax.random.PRNGKey(3), (4, 98), jnp.float64)
    q = denormalize(robot, np.asarray(pred))  # (4, 14, 7)
    weight = jnp.ones(4, jnp.float64)
    exact = end_keypoints(robot, q[:, -5:])  # (4, 5, 2, 3)
    off = exact.copy()
    off[:, 0, 1] += np.array([0.0, 0.02, 0.0])  # the first of the 5 commands' tool point 2 cm off
    target = lambda e: EndTarget(kin, jnp.asarray(home), jnp.asarray(half), jnp.asarray(e))  # noqa: E731
    assert float(end_loss(pred, weight, target(exact))) == pytest.approx(0.0, abs=1e-12)
    assert float(end_loss(pred, weight, target(off))) == pytest.approx(0.02**2 / END_SCALE**2 / 5, rel=1e-9)
    # the last 4 commands' targets are exact: the miss on the command before them does not count
    assert float(end_loss(pred, weight, target(off[:, 1:]))) == pytest.approx(0.0, abs=1e-12)


def test_balanced_draws_give_every_platform_the_same_share():
    """(d20) trains on 291 robots of three platforms and 20 of the fourth: drawn uniformly, the fourth gets
    20/311 = 6% of the tasks; balanced, each platform gets 1/4 (and robots within a platform stay uniform)."""
    from armfleet.meta.train import platform_weights

    group = jnp.asarray([0] * 97 + [1] * 97 + [2] * 97 + [3] * 20, jnp.float32)
    p = np.asarray(platform_weights(group))
    shares = [p[np.asarray(group) == g].sum() for g in range(4)]
    np.testing.assert_allclose(shares, 0.25, rtol=1e-6)
    np.testing.assert_allclose(p[-20:], 0.25 / 20, rtol=1e-6)
    draws = np.asarray(jax.random.choice(jax.random.PRNGKey(0), 311, (20000,), p=jnp.asarray(p)))
    assert abs(np.mean(draws >= 291) - 0.25) < 0.02  # 0.02: over 6 standard errors of a share from 20,000 draws


def test_padded_draws_are_jax_random_choice_bit_for_bit():
    """The step draws its meta-batch from ids padded to the fleet's size (so every scenario shares one compiled
    step): for every count and key, the same robots in the same order as jax.random.choice on the unpadded ids,
    with and without replacement (fewer robots than the meta-batch), in jit with the count traced. Were the
    padding's sort keys not last or the threefry bits of element i to depend on the length, this would fail."""
    from armfleet.meta.train import draw_of, draw_robots, padded_ids

    rng = np.random.default_rng(0)
    width, batch = 400, 8
    draw = jax.jit(draw_robots, static_argnames=("size", "draw"))
    for n in (1, 5, 8, 21, 63, 311, 400):
        ids = rng.choice(1000, n, replace=False)
        padded, counts = padded_ids(ids[None], width)
        assert padded.shape == (1, width) and counts.tolist() == [n]
        for seed in range(20):
            key = jax.random.fold_in(jax.random.PRNGKey(5), seed)
            want = jax.random.choice(key, jnp.asarray(ids), (batch,), replace=n < batch)
            got = draw(key, jnp.asarray(padded[0]), jnp.int32(n), size=batch, draw=draw_of(n, batch))
            assert np.array_equal(np.asarray(got), np.asarray(want)), (n, seed)
    with pytest.raises(ConfigError, match="401 training robots do not fit a padding width of 400"):
        padded_ids(np.zeros((1, 401), int), width)


def test_trainings_of_other_sizes_and_lengths_share_one_step_program(tiny_fleet):
    """Two trainings of ours on 12 and 20 robots, 1 and 3 epochs (a constant rate): one compiled step between
    them, where the step's shapes once held the number of training robots (one per scenario and method). The
    training config is the blr tests' (lengths aside; the every-method test trains blr with it), whose ours step
    (8 robots) is then this one too: in the suite's worker it is compiled once between the three tests (4.4 s of
    compile CPU it took here with a config of its own, benchmarks/suite_compile.py), and the check does not
    depend on their order."""
    from armfleet.meta.train import train_step_runs

    data = tiny_fleet[3]
    sizes = [train_step_runs._cache_size()]
    for n, epochs in ((12, 1), (20, 3)):
        cfg = TrainConfig(epochs=epochs, meta_batch=4, learning_rate=1e-3)
        meta_train_runs(MethodConfig(method="ours"), cfg, data, np.arange(n)[None], keys=jax.random.PRNGKey(1)[None])
        sizes.append(train_step_runs._cache_size())
    assert sizes[2] == sizes[1] <= sizes[0] + 1, sizes  # the second training added no program, the first one at most


def test_the_optimiser_states_in_one_program_are_the_eager_ones():
    """make_step's Adam states of S runs (one compiled program) are the per-leaf eager vmap's for every
    schedule: the same leaves, dtypes and weak types, and the same values (zeros and counts), so the training's
    bits are unchanged. (A small tree of the meta-parameters' kinds: matrices, vectors, a scalar per run.)"""
    from armfleet.meta.train import SCHEDULES, _init_states, optimizer, schedule_steps, step_config

    params = {"w": jnp.ones((3, 4, 5)), "b": jnp.full((3, 5), 0.5), "inner_lr": jnp.asarray([0.1, 0.2, 0.3])}
    for schedule in SCHEDULES:
        cfg = TrainConfig(schedule=schedule, meta_batch=4)
        eager = jax.vmap(optimizer(cfg, 40).init)(params)
        jitted = _init_states(params, cfg=step_config(cfg), total=schedule_steps(cfg, 40))
        assert jax.tree_util.tree_structure(jitted) == jax.tree_util.tree_structure(eager)
        for a, b in zip(jax.tree_util.tree_leaves(eager), jax.tree_util.tree_leaves(jitted)):
            assert (a.dtype, a.shape, a.weak_type) == (b.dtype, b.shape, b.weak_type), schedule
            np.testing.assert_array_equal(a, b)


def test_runs_initialised_one_by_one_are_the_vmapped_init_bit_for_bit():
    """make_step draws each run's initial meta-parameters on its own key (programs that do not depend on the
    number of runs): the vmapped init's arrays, dtypes and weak types (ours': the encoder's and hypernetwork's
    layers and the decoder's draws, the kinds every method's init makes)."""
    from armfleet.meta.train import init_runs

    keys, cfg = jax.random.split(jax.random.PRNGKey(3), 3), MethodConfig(method="ours")
    vmapped, stacked = jax.vmap(lambda k: init(k, cfg))(keys), init_runs(keys, cfg)
    assert jax.tree_util.tree_structure(stacked) == jax.tree_util.tree_structure(vmapped)
    for a, b in zip(jax.tree_util.tree_leaves(vmapped), jax.tree_util.tree_leaves(stacked)):
        assert (a.dtype, a.shape, a.weak_type) == (b.dtype, b.shape, b.weak_type)
        np.testing.assert_array_equal(a, b)


def test_every_methods_initial_decoder_is_centred_on_the_mean_input_and_nothing_else_moves():
    """TrainConfig.centred_init: each method's centre sets the hidden biases of the one decoder it starts from
    (ours/AVI/blr: the hypernetwork's output bias; MAML: phi_0; VERSA: the decoder of [alpha, z], z's mean 0) to
    -mean W1, so every hidden pre-activation alpha W1 + b1 is 0 at the mean input; every other number keeps its
    bits. Each run gets its own mean."""
    from armfleet.meta.methods import REGISTRY, Z_DIM
    from armfleet.meta.train import init_runs
    from armfleet.models.decoder import ALPHA_DIM, HIDDEN, n_params, unflatten

    keys = jax.random.split(jax.random.PRNGKey(4), 2)
    mean = np.array([[5.8, -2.0, 0.3, 1.1, -0.7, 2.4], [-1.0, 0.5, 3.0, 0.0, 2.2, -4.1]])
    for method in METHODS:
        cfg = MethodConfig(method=method)
        assert REGISTRY[method].centre is not None, method
        plain, centred = init_runs(keys, cfg), init_runs(keys, cfg, mean)
        assert jax.tree_util.tree_structure(plain) == jax.tree_util.tree_structure(centred)
        moved = [(a, b) for a, b in zip(jax.tree_util.tree_leaves(plain), jax.tree_util.tree_leaves(centred))
                 if not np.array_equal(a, b)]
        assert len(moved) == 1, method  # one decoder vector, per run
        before, after = (np.asarray(x) for x in moved[0])
        assert after.dtype == before.dtype == np.float32 and after.shape == before.shape, method
        in_dim = next(d for d in (ALPHA_DIM, ALPHA_DIM + Z_DIM) if n_params(d) == before.shape[-1])
        lo, hi = in_dim * HIDDEN, (in_dim + 1) * HIDDEN  # b1's place in the flat vector
        np.testing.assert_array_equal(np.delete(after, np.s_[lo:hi], axis=-1),
                                      np.delete(before, np.s_[lo:hi], axis=-1))
        for s in range(2):
            w1, b1, _, _ = unflatten(after[s], in_dim)
            x = np.concatenate([mean[s], np.zeros(in_dim - ALPHA_DIM)])
            pre = x @ np.asarray(w1, np.float64) + np.asarray(b1, np.float64)
            assert np.abs(pre).max() < 1e-5 * (1 + np.abs(x) @ np.abs(np.asarray(w1))).max(), method
            assert np.abs(b1).max() > 0.1, method  # it was 0 (He init) and moved


def test_the_mean_decoder_input_is_over_each_runs_training_robots_valid_pairs(rng):
    from armfleet.meta.train import TaskData, mean_inputs

    alpha, valid = rng.normal(size=(5, 7, 6)), (rng.uniform(size=(5, 7)) > 0.3).astype(np.float32)
    ids = np.array([[0, 2, 3], [1, 4, 0]])
    got = mean_inputs(TaskData(alpha=alpha, tau=np.zeros((5, 7, 98)), valid=valid), ids)
    for s, row in enumerate(ids):
        pairs = [alpha[r, n] for r in row for n in range(7) if valid[r, n]]
        np.testing.assert_allclose(got[s], np.mean(pairs, axis=0), rtol=1e-12)
    none = mean_inputs(TaskData(alpha=alpha, tau=np.zeros((5, 7, 98)), valid=np.zeros_like(valid)), ids)
    np.testing.assert_array_equal(none, 0.0)  # no valid pair: no shift, not NaN
    with pytest.raises(ConfigError, match="centred_init"):
        TrainConfig(centred_init="yes")


def test_a_chunk_of_steps_gives_the_bits_of_one_call_per_step(tiny_fleet):
    """meta_train_runs runs up to STEP_CHUNK steps per call (a loop inside one program: one dispatch per chunk).
    Two runs of ours (second order) and of maml, 2 epochs of 19 steps each (one chunk of 32, then 6): params, Adam
    state and the epochs' mean losses are those of 38 calls of a one-step program written here as the step was
    (jit of the same loss and optimizer), bit for bit. A loop body compiled otherwise than the step would fail."""
    from armfleet.meta.train import STEP_CHUNK, _loss, _optimizer, make_step, query_size, schedule_steps
    from armfleet.meta.train import step_config, step_ids

    data = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), tiny_fleet[3])
    ids, cfg = CHUNK_RUNS
    keys = jax.random.split(jax.random.PRNGKey(4), 2)
    assert STEP_CHUNK < 38
    for method in ("ours", "maml"):
        mcfg = MethodConfig(method=method)
        (params, opt_state), _ = make_step(mcfg, cfg, data, ids, keys=keys)
        pids, counts, draw = step_ids(cfg, data, ids)
        n_query, total = query_size(cfg, data), schedule_steps(cfg, ids.shape[1])
        k_run = jax.vmap(lambda k: jax.random.split(k)[1])(keys)

        @jax.jit
        def one_step(params, opt_state, index):
            def one(p, s, k, i, c):
                loss, grads = jax.value_and_grad(_loss)(p, k, data, i, c, draw, mcfg, step_config(cfg), n_query)
                updates, s = _optimizer(step_config(cfg), total).update(grads, s, p)
                return optax.apply_updates(p, updates), s, loss

            ks = jax.vmap(lambda k: jax.random.fold_in(k, index))(k_run)
            return jax.vmap(one)(params, opt_state, ks, pids, counts)

        state, epoch_means = (params, opt_state), []
        for epoch in range(2):
            total_loss = 0.0
            for i in range(epoch * 19, epoch * 19 + 19):
                *state, loss = one_step(*state, np.uint32(i))
                total_loss = total_loss + loss
            epoch_means.append((np.asarray(total_loss) / 19).tolist())
        logged = []
        got = meta_train_runs(mcfg, cfg, tiny_fleet[3], ids, keys=keys, log=logged.append)
        want = jax.tree_util.tree_leaves(state[0])
        assert all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(jax.tree_util.tree_leaves(got), want))
        assert [m["loss"] for m in logged] == epoch_means, method
        (p2, s2), step = make_step(mcfg, cfg, data, ids, keys=keys)  # the bound step: one call, or a chunk
        state2, first = step((p2, s2), 0)
        state2, rest = step(state2, 1, STEP_CHUNK)
        assert first.shape == (2,) and rest.shape == (STEP_CHUNK, 2)
        with pytest.raises(ConfigError, match="between 1 and"):
            step(state2, 0, STEP_CHUNK + 1)


def test_jitted_decoders_and_encoder_give_the_eager_bits(tiny_fleet):
    """predict_many, decode_many and encode_task run as one jitted program each (evaluation calls them thousands
    of times a run): the same bits as the operations run one by one, for every method."""
    from armfleet.meta import decode_many, encode_task, predict_many
    from armfleet.models.mlp import mlp

    data = tiny_fleet[3]
    sup = Support(jnp.asarray(data.alpha[0, :5], jnp.float32), jnp.asarray(data.tau[0, :5], jnp.float32))
    alpha = jnp.asarray(data.alpha[1, :37], jnp.float32)
    for method in METHODS:
        cfg = MethodConfig(method=method)
        params = init(jax.random.PRNGKey(3), cfg)
        # the default 20 draws, as the every-method test's: the adaptation's programs (one per operation, run
        # eagerly, and blr's compiled one) are compiled once between the three tests (with 4 draws here and in the
        # next test, the two took 24 s against 11 s, measured after the every-method test in one process)
        states, _ = adapt_samples(params, sup, jax.random.PRNGKey(1), cfg)
        eager = jax.vmap(lambda s: predict(params, s, alpha, cfg))(states)
        assert np.array_equal(predict_many(params, states, alpha, cfg), np.asarray(eager)), method
        if "encoder" in params:
            out = mlp(params["encoder"], sup.tau.reshape(-1))
            assert np.array_equal(np.asarray(encode_task(params, sup)[0]), np.asarray(out[:2])), method
    phis = jnp.stack([init_decoder(k) for k in jax.random.split(jax.random.PRNGKey(5), 3)])
    assert np.array_equal(decode_many(phis, alpha), np.asarray(jax.vmap(lambda p: decode(p, alpha))(phis)))


def test_a_compiled_adaptation_is_the_operation_by_operation_one_to_float_rounding(tiny_fleet):
    """blr adapts as one compiled program (Method.compiled: about 830 programs one operation at a time made a
    cold `armfleet adapt` 3x slower): the policies, losses and draws of adapt_policies are those of the same
    function run operation by operation, to float rounding (XLA fuses and orders the compiled program's sums
    otherwise: about 1e-6 on decoder weights of order 1, measured)."""
    from armfleet.meta import REGISTRY, adapt_policies
    from armfleet.meta.methods import _adapt_policies

    data = tiny_fleet[3]
    sup = Support(jnp.asarray(data.alpha[0, :5], jnp.float32), jnp.asarray(data.tau[0, :5], jnp.float32))
    compiled = [m for m in METHODS if REGISTRY[m].compiled]
    assert compiled == ["blr"]
    for method in compiled:
        cfg = MethodConfig(method=method)
        params = init(jax.random.PRNGKey(3), cfg)
        got = adapt_policies(params, sup, jax.random.PRNGKey(1), cfg, 20)  # the default draws (the test above)
        want = _adapt_policies(params, sup, jax.random.PRNGKey(1), cfg, 20)
        assert [np.shape(g) for g in got] == [(1, 938), (1,), (20, 938)]
        for g, w in zip(got, want):
            np.testing.assert_allclose(np.asarray(g), np.asarray(w), rtol=1e-5, atol=1e-5)


def test_normal_draws_equal_jax_random_normal():
    """Parameter initialisation draws its normals by size class (one compiled program per power of two instead
    of one per shape): the same bits as jax.random.normal, eagerly and under vmap (as init runs for S runs)."""
    from armfleet.models.mlp import normal

    keys = jax.random.split(jax.random.PRNGKey(2), 3)
    for shape in ((1,), (6, 8), (8, 98), (98, 64), (3, 3, 1, 16), (65,)):
        want = np.stack([np.asarray(jax.random.normal(k, shape)).view(np.uint32) for k in keys])
        for k, w in zip(keys, want):
            assert np.array_equal(np.asarray(normal(k, shape)).view(np.uint32), w), shape
        # under vmap, each key's draw (a vmapped jax.random.normal would be one more program per shape to compile)
        assert np.array_equal(np.asarray(jax.vmap(lambda k: normal(k, shape))(keys)).view(np.uint32), want), shape


def test_small_spd_solves_match_numpy(x64):
    """blr's Cholesky and triangular solves (XLA loops, armfleet.meta.linalg) against NumPy, batched, and the
    solve's gradient against finite differences."""
    from armfleet.meta.linalg import cholesky, solve_lower, solve_upper, spd_solve

    rng = np.random.default_rng(0)
    m = rng.normal(size=(4, 9, 9))
    a = m @ np.swapaxes(m, -1, -2) + 0.1 * np.eye(9)
    b = rng.normal(size=(4, 9, 5))
    low = np.asarray(cholesky(jnp.asarray(a)))
    np.testing.assert_allclose(low, np.linalg.cholesky(a), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(spd_solve(jnp.asarray(a), jnp.asarray(b))), np.linalg.solve(a, b),
                               rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(low @ np.asarray(solve_lower(jnp.asarray(low), jnp.asarray(b))), b, atol=1e-10)
    up = np.swapaxes(low, -1, -2)
    np.testing.assert_allclose(up @ np.asarray(solve_upper(jnp.asarray(up), jnp.asarray(b))), b, atol=1e-10)
    # the loops' gradient (blr's calibration differentiates spd_solve): against central differences, batched
    loss = jax.jit(lambda a, b: jnp.sum(jnp.sin(spd_solve(a, b))))
    ga, gb = jax.jit(jax.grad(loss, argnums=(0, 1)))(jnp.asarray(a), jnp.asarray(b))
    da, db = rng.normal(size=a.shape), rng.normal(size=b.shape)
    da = da + np.swapaxes(da, -1, -2)  # a symmetric direction: a + h da stays positive definite
    h = 1e-6
    fd = (loss(a + h * da, b + h * db) - loss(a - h * da, b - h * db)) / (2 * h)
    assert float(jnp.vdot(ga, da) + jnp.vdot(gb, db)) == pytest.approx(float(fd), rel=1e-6)


def test_epochs_for_meets_min_steps_and_max_steps_wins():
    """The paper preset's budgets: (a) trains 97 robots per split (3 steps an epoch), (b) 388 (12), (c) 291 (9)."""
    from armfleet.meta.train import epochs_for

    assert epochs_for(TrainConfig(), 97) == 1000  # the paper's rule: epochs
    assert epochs_for(TrainConfig(min_steps=6000), 97) == 2000
    assert epochs_for(TrainConfig(min_steps=6001), 97) == 2001  # rounded up to whole epochs
    assert epochs_for(TrainConfig(min_steps=6000), 388) == 1000  # already 12,000 steps
    assert epochs_for(TrainConfig(min_steps=6000, max_steps=1000), 291) == 111  # the cap wins
    with pytest.raises(ConfigError, match="min_steps 0 must be"):
        TrainConfig(min_steps=0)


#: the two tests of blr_task_space compile one program (40 iterations, 5.1-5.4 s of compile CPU): in one xdist worker,
#: one after the other, the second loads it; on two workers at once each compiled it (benchmarks/suite_compile.py)
TASK_SPACE = pytest.mark.xdist_group("blr_task_space")


def _task_space_case(noise_m=0.0, m=200):
    """A decoder whose last waypoint's outputs are perturbed from a 'true' one (the prior is off), and workspace
    goals that the true decoder reaches on the Panda's description, optionally with Gaussian noise (m)."""
    from armfleet.meta import Workspace
    from armfleet.robots.kinematics import tool_points
    from armfleet.robots.platforms import load

    nominal = _nominal64(load("panda"))
    true = init_decoder(jax.random.PRNGKey(21)).astype(jnp.float64)
    prior = true.at[-98 * 9:].add(0.05 * jax.random.normal(jax.random.PRNGKey(22), (98 * 9,), jnp.float64))
    alpha = jax.random.normal(jax.random.PRNGKey(23), (m, 6), jnp.float64)
    goals = tool_points(nominal.kin, decode(true, alpha)[:, -7:] * nominal.half + nominal.home)
    goals = goals + noise_m * jax.random.normal(jax.random.PRNGKey(24), goals.shape, jnp.float64)
    g = 1e-2 * jnp.eye(9, dtype=jnp.float64)  # a weak prior on the last layer
    log_noise = jnp.full(98, -4.0, jnp.float64)
    return nominal, prior, Workspace(goals, alpha), g, log_noise


def _task_space_objective(w_last, prior, g, log_noise, nominal, workspace, noise):
    """The negative log posterior of blr_task_space, written out independently: the prior's quadratic form
    column by column, and the workspace goals' squared misses through the description's float64 FK."""
    from armfleet.models.decoder import unflatten
    from armfleet.robots.kinematics import tool_points

    w1, b1, w2, b2 = unflatten(prior)
    w0 = jnp.concatenate([w2, b2[None]], 0)[:, -7:]
    h = jax.nn.relu(workspace.alpha @ w1 + b1)
    h = jnp.concatenate([h, jnp.ones((h.shape[0], 1))], axis=1)
    d = w_last - w0
    quad = sum(d[:, j] @ g @ d[:, j] * jnp.exp(-log_noise[91 + j]) for j in range(7))
    reach = tool_points(nominal.kin, (h @ w_last) * nominal.half + nominal.home)
    return 0.5 * quad + 0.5 * jnp.sum((workspace.goals - reach) ** 2) / noise**2


@TASK_SPACE
def test_blr_task_space_step_is_the_posterior_mode_and_reaches_the_workspace(x64):
    """blr_task_space's damped Gauss-Newton result is a stationary point of the negative log posterior written out
    independently (its gradient, by jax.grad, is below 1e-5 of the prior's after 40 steps), it reaches the
    workspace goals far better than the prior it started from, and it leaves the decoder's other 91 outputs and
    first layer as they were."""
    from armfleet.meta import blr_task_space
    from armfleet.models.decoder import unflatten
    from armfleet.robots.kinematics import tool_points

    nominal, prior, ws, g, log_noise = _task_space_case()
    theta, lam, s2 = blr_task_space(prior, g, log_noise, nominal, ws, noise=3e-3, iters=40)
    last = lambda t: jnp.concatenate([unflatten(t)[2], unflatten(t)[3][None]], 0)[:, -7:]  # noqa: E731
    grad = jax.jit(jax.grad(_task_space_objective))  # the same maths, one program instead of op-by-op dispatch
    g_mode = np.linalg.norm(grad(last(theta), prior, g, log_noise, nominal, ws, 3e-3))
    g_prior = np.linalg.norm(grad(last(prior), prior, g, log_noise, nominal, ws, 3e-3))
    assert g_mode < 1e-5 * g_prior
    miss = lambda t: np.linalg.norm(  # noqa: E731
        tool_points(nominal.kin, decode(t, ws.alpha)[:, -7:] * nominal.half + nominal.home) - ws.goals, axis=-1)
    assert miss(theta).mean() < 0.01 * miss(prior).mean()
    np.testing.assert_array_equal(np.asarray(decode(theta, ws.alpha))[:, :91],
                                  np.asarray(decode(prior, ws.alpha))[:, :91])
    np.testing.assert_array_equal(np.asarray(theta[:56]), np.asarray(prior[:56]))
    assert lam.shape == (63, 63) and float(s2) < 1e-8  # the true decoder is in the model: nothing left to explain
    np.testing.assert_allclose(lam, lam.T, atol=1e-6 * float(jnp.abs(lam).max()))


@TASK_SPACE
def test_blr_task_space_noise_estimate_finds_the_goals_noise(x64):
    """Where the workspace goals carry Gaussian noise of 2 mm per coordinate, the step's leftover variance
    s_hat^2 (the part of blr's predictive region its draws do not carry) estimates it: within 15% of (2 mm)^2
    for 3 x 200 coordinates less 63 fitted parameters (the estimate's standard error there is about 6%)."""
    from armfleet.meta import blr_task_space

    nominal, prior, ws, g, log_noise = _task_space_case(noise_m=2e-3)
    # the step test's 40 iterations (a static argument): one compiled program between the two tests, where 8 here
    # compiled a second one (5.7 s of CPU, benchmarks/suite_compile.py); s_hat^2 moved by 0.2% of (2 mm)^2
    _, _, s2 = blr_task_space(prior, g, log_noise, nominal, ws, noise=2e-3, iters=40)
    assert float(s2) == pytest.approx(4e-6, rel=0.15)


def test_coverage_region_widened_by_the_methods_end_noise():
    """coverage90's ``noise``: samples that agree with each other 1 cm from every goal cover none of them; with
    a predicted variance per coordinate of (1 cm)^2 the 90% region (radius 2.5 sigma) covers every goal, and
    with (0.3 cm)^2 (radius 0.75 cm) none."""
    from armfleet.eval import coverage90

    goals = np.zeros((50, 3))
    ends = np.tile([0.01, 0.0, 0.0], (20, 50, 1)) + 1e-5 * np.random.default_rng(0).normal(size=(20, 50, 3))
    assert coverage90(ends, goals) == 0.0
    assert coverage90(ends, goals, 1e-4) == 1.0
    assert coverage90(ends, goals, 0.003**2) == 0.0


def test_consistent_latents_are_the_brute_force_nearest_reference_bit_for_bit():
    # the k-d tree's choice is the brute-force argmin's over all references (the lower index on an exact tie),
    # and the match distance the same float64 bits: the meta-learners' labels do not depend on the search
    from armfleet.meta import consistent_latents
    from armfleet.models.vae import encode, init_vae

    rng = np.random.default_rng(0)
    ref_ends = rng.uniform(-0.3, 0.3, (300, 3))
    ref_ends[7] = ref_ends[3]  # two references at one point: the brute force takes index 3
    ends = np.concatenate([rng.uniform(-0.4, 0.4, (400, 3)), ref_ends[[3, 10]], ref_ends[[5]] + 1e-12])
    vae = init_vae(jax.random.PRNGKey(0))
    ref_tau = rng.uniform(-1, 1, (300, 98)).astype(np.float32)
    alpha, dist = consistent_latents(ends.reshape(-1, 1, 3), ref_ends, ref_tau, vae)
    d2 = ((ends[:, None] - ref_ends[None]) ** 2).sum(-1)
    nearest = np.argmin(d2, axis=1)
    assert nearest[400] == 3
    ref_alpha = np.asarray(encode(vae, jnp.asarray(ref_tau))[0])
    assert alpha.shape == (403, 1, 6) and np.array_equal(alpha[:, 0], ref_alpha[nearest])
    assert np.array_equal(dist[:, 0], np.sqrt(d2[np.arange(403), nearest])) and dist[400, 0] == 0.0
