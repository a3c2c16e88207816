"""The learning stack: gradients against finite differences, adaptation on a tiny fleet, EM, checkpoints."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from armfleet.checkpoint import load_checkpoint, save_checkpoint
from armfleet.data import GenerateConfig, TargetConfig, generate
from armfleet.errors import FileFormatError
from armfleet.meta import METHODS, MethodConfig, Support, TrainConfig, adapt_samples, init, meta_train
from armfleet.meta import best_sample, predict, task_loss, train_oracle
from armfleet.models import N_PARAMS, init_decoder, train_vae, trajectory_loss
from armfleet.policy import PolicyConfig, train_em
from armfleet.policy.reference import reference_data


@pytest.fixture
def x64():
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", False)


def _support(key, k=5, dtype=jnp.float64):
    ka, kt = jax.random.split(key)
    return Support(jax.random.normal(ka, (k, 6), dtype), jax.random.normal(kt, (k, 98), dtype))


def test_decoder_has_the_papers_938_parameters():
    assert N_PARAMS == 938 == init_decoder(jax.random.PRNGKey(0)).size


def test_inner_gradient_matches_finite_differences(x64):
    support = _support(jax.random.PRNGKey(1))
    phi = init_decoder(jax.random.PRNGKey(2)).astype(jnp.float64)
    grad = jax.grad(trajectory_loss)(phi, support.alpha, support.tau)
    for i in range(5):
        v = jax.random.normal(jax.random.PRNGKey(10 + i), phi.shape, jnp.float64)
        h = 1e-6
        fd = (trajectory_loss(phi + h * v, *support) - trajectory_loss(phi - h * v, *support)) / (2 * h)
        assert float(jnp.dot(grad, v)) == pytest.approx(float(fd), rel=1e-6, abs=1e-9)


def test_meta_gradient_is_second_order_and_matches_finite_differences(x64):
    support, query = _support(jax.random.PRNGKey(3)), _support(jax.random.PRNGKey(4), k=20)
    weight = jnp.ones(20, jnp.float64)
    key = jax.random.PRNGKey(5)
    exact, first = MethodConfig(method="ours"), MethodConfig(method="ours", first_order=True)
    params = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), init(jax.random.PRNGKey(6), exact))
    params["inner_lr"] = jnp.asarray(0.5, jnp.float64)

    def loss(p, cfg):
        return task_loss(p, support, query, weight, key, cfg, 5e-3)

    grad = jax.grad(loss)(params, exact)
    grad_first = jax.grad(loss)(params, first)
    direction = jax.tree_util.tree_map(lambda a: jax.random.normal(jax.random.PRNGKey(7), a.shape, a.dtype), params)
    dot = lambda a, b: sum(jnp.vdot(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))  # noqa: E731
    h = 1e-8  # small enough not to cross a ReLU kink of the 480 hidden units (1e-6 does, by 0.5%)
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
    params = meta_train(cfg, TrainConfig(epochs=400, meta_batch=10, learning_rate=1e-3), data, train,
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
        oracle = train_oracle(data.alpha[r], data.tau[r], data.valid[r], key=jax.random.PRNGKey(2), steps=1500)
        oracles.append(float(trajectory_loss(oracle, qa, qt)))
        best = best_sample(states, losses)
        chosen.append(float(trajectory_loss(best, qa, qt)))
    assert np.mean(after) < np.mean(before)
    assert np.mean(after) < np.mean(reference)
    assert np.mean(oracles) < np.mean(reference)  # the oracle is a real upper reference
    assert np.mean(chosen) <= np.max(after)


def test_every_method_trains_and_predicts(tiny_fleet):
    _, _, _, data = tiny_fleet
    for method in METHODS:
        cfg = MethodConfig(method=method)
        params = meta_train(cfg, TrainConfig(epochs=3, meta_batch=4), data, np.arange(8), key=jax.random.PRNGKey(0))
        sup = Support(jnp.asarray(data.alpha[0, :5], jnp.float32), jnp.asarray(data.tau[0, :5], jnp.float32))
        states, losses = adapt_samples(params, sup, jax.random.PRNGKey(1), cfg)
        pred = predict(params, states[0], sup.alpha, cfg)
        assert pred.shape == (5, 98) and losses.shape == (20,) and np.all(np.isfinite(losses))


def test_em_raises_the_mean_reward(tiny_fleet):
    _, ref, vae, _ = tiny_fleet
    rewards = []
    box = (np.array(TargetConfig().center), np.array(TargetConfig().half_extents))
    train_em(vae["decoder"], ref.robot, box, key=jax.random.PRNGKey(0), cfg=PolicyConfig(iterations=60),
             log=lambda m: rewards.append(m["mean_reward_m"]))
    assert np.mean(rewards[-10:]) > np.mean(rewards[:10]) + 0.02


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
    """blr's closed form equals an independent solve of min ||H W - T||^2 / sigma^2 + lambda ||W - W0||^2
    (the augmented least-squares system), and its gradients through the solve match finite differences."""
    from armfleet.meta import blr_posterior
    from armfleet.models.decoder import unflatten

    support = _support(jax.random.PRNGKey(11))
    phi = init_decoder(jax.random.PRNGKey(12)).astype(jnp.float64)
    log_lam, log_noise = jnp.asarray(0.3), jnp.asarray(-2.0)
    theta, precision = blr_posterior(phi, support, log_lam, log_noise)
    w1, b1, w2, b2 = (np.asarray(a) for a in unflatten(phi))
    h = np.concatenate([np.maximum(np.asarray(support.alpha) @ w1 + b1, 0), np.ones((5, 1))], axis=1)
    lam, noise = np.exp(0.3), np.exp(-2.0)
    w0 = np.concatenate([w2, b2[None]])
    lhs = np.concatenate([h / np.sqrt(noise), np.sqrt(lam) * np.eye(9)])
    rhs = np.concatenate([np.asarray(support.tau) / np.sqrt(noise), np.sqrt(lam) * w0])
    expected = np.linalg.lstsq(lhs, rhs, rcond=None)[0]
    _, _, w2_post, b2_post = unflatten(theta)
    np.testing.assert_allclose(np.concatenate([w2_post, b2_post[None]]), expected, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(precision, lhs.T @ lhs, rtol=1e-12)
    np.testing.assert_array_equal(theta[:56], phi[:56])  # the first layer is the generated one

    def loss(p):
        return trajectory_loss(blr_posterior(p["phi"], support, p["lam"], p["noise"])[0], support.alpha,
                               support.tau * 0.5)

    p = {"phi": phi, "lam": log_lam, "noise": log_noise}
    grad = jax.grad(loss)(p)
    for i in range(3):
        v = jax.tree_util.tree_map(lambda a: jax.random.normal(jax.random.PRNGKey(20 + i), a.shape, a.dtype), p)
        step = 1e-7
        plus = jax.tree_util.tree_map(lambda a, b: a + step * b, p, v)
        minus = jax.tree_util.tree_map(lambda a, b: a - step * b, p, v)
        fd = (loss(plus) - loss(minus)) / (2 * step)
        dot = sum(float(jnp.vdot(g, d)) for g, d in zip(jax.tree.leaves(grad), jax.tree.leaves(v)))
        assert dot == pytest.approx(float(fd), rel=1e-5, abs=1e-9)
