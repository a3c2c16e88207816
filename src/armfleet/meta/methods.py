"""The meta-learners: ours (Sec. IV-B, Eq. 4), MAML (Eq. 3), VERSA and AVI (Sec. V-B), as pure functions.

Notation: a task is one robot; its support set (5 demonstrations) is (alpha_s, tau_s), its query set
(alpha_q, tau_q); L(phi, D) is :func:`armfleet.models.decoder.trajectory_loss` (negative Gaussian
log-likelihood of the 938-parameter decoder, up to a constant).

* ours:  z ~ q_psi(z | tau_s) (encoder 490 -> 128 -> 64 -> 32 -> 2-D Gaussian), phi = p_varphi(z)
  (2 -> 32 -> 64 -> 128 -> 256 -> 938), theta = phi - lambda grad_phi L(phi, support) (one step, learnable
  lambda, differentiated through: second order); loss (Eq. 4) = L(theta, query) + beta KL(q_psi || N(0, I)).
* maml:  theta = phi_0 - lambda grad L(phi_0, support); loss = L(theta, query) (Eq. 3).
* versa: z ~ q_psi(z | tau_s); one platform-independent decoder of [alpha, z] (8 -> 8 -> 98); loss =
  L(query) + beta KL.
* avi:   ours without the gradient step: theta = phi = p_varphi(z).
* blr:   beyond the paper: ours followed by the exact Bayesian posterior of the decoder's last layer given the
  support set, under a prior centred at ours' gradient-stepped weights (:func:`blr_posterior`). Meta-trained as
  ours (the same loss, keys and bits: ``train_adapt`` is ours' adapt); then, everything else fixed, its
  prior-to-noise ratio and noise scales are fitted on the training robots (``Method.calibrated``): the ratio by
  L(posterior mean, query) (+ the task-space term), the noise scales by the predictive negative log-likelihood
  of the query (:func:`blr_predictive_nll`). Adapting to a new robot whose description the support set carries
  (``Support.nominal``), the ratio is lowered from the calibrated one where the demonstrations, left out one at
  a time, are reached better (:func:`blr_task_ratio`), and the draws' noise scale is the left-out residuals'
  (:func:`blr_loo_noise_scale`). Where the support set also carries workspace goals (``Support.workspace``),
  a task-space step follows: the last waypoint's outputs refitted, by damped Gauss-Newton from that posterior as
  the prior, to reach the goals through the description (:func:`blr_task_space`); its leftover variance widens
  the predictive region (``Method.end_noise``). Its policy is the posterior mean (``Method.point``); its 20 draws
  from the posterior give the predictive region. Measured (scenario b, 2-3 training seeds; the README's
  reaching section): meta-training through the posterior instead, the prior at the generated weights (this method's
  first form) or at the stepped ones, gave 3.8-4.3 cm where ours gave 1.2.

Beyond the paper, for every method: the outer loss may add ``end_weight`` x :func:`end_loss`, the squared miss
of the query trajectories' end positions through the training robot's forward kinematics (the quantity the
reaching error measures). Meta-training knows the simulated training robots' kinematics; adaptation to a new
robot still uses its demonstrations only.

Every method is a :class:`Method` in :data:`REGISTRY`: ``init(key, cfg) -> params``,
``adapt(params, support, key, cfg) -> (state, kl)``, where the state is what ``predict(params, state, alpha)``
decodes with (theta, or z for VERSA).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from armfleet.errors import ConfigError
from armfleet.meta.linalg import cholesky, solve_upper, spd_solve
from armfleet.models.decoder import ALPHA_DIM, HIDDEN, OUT, decode, init_decoder, n_params, trajectory_loss
from armfleet.models.mlp import gaussian_kl, init_mlp, mlp

METHODS = ("ours", "maml", "versa", "avi", "blr")
#: the methods of the paper's tables (the default of `armfleet reproduce`)
PAPER_METHODS = ("ours", "maml", "versa", "avi")
Z_DIM = 2
SHOTS = 5


@dataclasses.dataclass(frozen=True)
class MethodConfig:
    method: str = "ours"
    inner_lr: float = 0.1
    first_order: bool = False
    #: gradient steps of the inner loop (the paper: 1)
    inner_steps: int = 1
    #: one learnable inner learning rate per decoder parameter (Meta-SGD, Li et al. 2017) instead of one scalar
    meta_sgd: bool = False
    encoder: tuple[int, ...] = (128, 64, 32)
    hypernet: tuple[int, ...] = (32, 64, 128, 256)

    def __post_init__(self):
        if self.method not in METHODS:
            raise ConfigError(f"unknown method {self.method!r}: choose one of {', '.join(METHODS)}")
        if isinstance(self.inner_steps, bool) or not isinstance(self.inner_steps, int) or self.inner_steps < 1:
            raise ConfigError(f"inner_steps must be a whole number >= 1, got {self.inner_steps}")
        if not (0 < self.inner_lr < float("inf")):
            raise ConfigError(f"inner_lr must be a positive number, got {self.inner_lr}")
        for name in ("encoder", "hypernet"):
            sizes = getattr(self, name)
            if not sizes or any(not isinstance(n, int) or isinstance(n, bool) or n < 1 for n in sizes):
                raise ConfigError(f"{name} must list positive layer sizes, got {sizes}")


class Nominal(NamedTuple):
    """A robot's description as its user has it (the platform's nominal URDF, never the true link lengths):
    its kinematics ``kin`` (KinParams, float32) and the normalisation ``home``/``half`` (7,) of its trajectories
    (:mod:`armfleet.models.normalize`). blr chooses its prior-to-noise ratio with it (:func:`blr_task_ratio`)."""

    kin: object
    home: jax.Array
    half: jax.Array

    @classmethod
    def of(cls, robot) -> Nominal:
        """The nominal description of ``robot`` (a :class:`armfleet.robots.robot.Robot`)."""
        from armfleet.models.normalize import scales

        home, half = scales(robot)
        kin = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), robot.kin_params())
        return cls(kin, jnp.asarray(home, jnp.float32), jnp.asarray(half, jnp.float32))


class Workspace(NamedTuple):
    """Where a new robot will be asked to reach: goals (M, 3) m drawn over the model's workspace box, and their
    action latents alpha (M, 6) = the sub-policy's mean pi(goal), the first stage of every rollout. blr's
    task-space step (:func:`blr_task_space`) asks the adapted decoder to reach them through the robot's
    description. No held-out goal is among them: they are drawn with a key of their own."""

    goals: jax.Array
    alpha: jax.Array


class Support(NamedTuple):
    """alpha (K, 6), tau (K, 98): K demonstrations of one robot; ``nominal``: the robot's description where
    the adaptation has one (a new robot, :class:`Nominal`; None for the training robots' tasks); ``workspace``:
    goals the robot will be asked to reach (:class:`Workspace`), where the adaptation may use the description
    there (blr's task-space step; None: no such step)."""

    alpha: jax.Array
    tau: jax.Array
    nominal: Nominal | None = None
    workspace: Workspace | None = None


class EndTarget(NamedTuple):
    """What the task-space term of one task's outer loss needs: the robot's kinematics ``kin`` (KinParams),
    its normalisation ``home``/``half`` (7,) and the query trajectories' end positions ``ends`` (Q, 3) in metres,
    or their end keypoints (Q, P, 3): the last P points of the chain (:func:`end_keypoints`)."""

    kin: object
    home: jax.Array
    half: jax.Array
    ends: jax.Array


#: length scale of the task-space term (m): an end-position error of END_SCALE costs as much as a unit of the
#: normalised trajectory loss
END_SCALE = 0.01


def end_keypoints(robot, q, points: int = 2) -> np.ndarray:
    """The last ``points`` chain points (..., points, 3) of ``robot`` at joint values q (..., 7), float64: with 2,
    the last joint's origin and the tool point, which fix the tool axis as well as the tool point (a pose target
    where the tool's orientation matters, as in a top-down grasp)."""
    from armfleet.robots.kinematics import chain_frames

    return chain_frames(robot.kin_params(), np.asarray(q, np.float64), np).points[..., -points:, :]


def end_loss(pred, query_weight, target: EndTarget):
    """Task-space term of the outer loss (beyond the paper): mean_k w_k ||FK(q_k) - p_k||^2 / END_SCALE^2 over the
    query set, q_k the last command of the predicted trajectory (denormalised), p_k the end position of the
    demonstration; with keypoints (``target.ends`` (Q, P, 3)) the sum over the last P chain points instead, and
    with keypoints of the last S commands (Q, S, P, 3) that sum's mean over those commands (a path term).
    Meta-training knows each training robot's kinematics (the simulated fleet); adaptation never uses them (the
    inner step and the support set are as in Eq. 4), so a new robot still needs only its demonstrations.
    pred (Q, 98), query_weight (Q,)."""
    from armfleet.robots.kinematics import chain_frames, tool_points

    last = pred.reshape(pred.shape[:-1] + (14, 7))[..., -1, :] * target.half + target.home
    if target.ends.ndim == last.ndim + 2:  # keypoints of the last S commands (Q, S, P, 3), mean over the S
        steps = target.ends.shape[-3]
        q = pred.reshape(pred.shape[:-1] + (14, 7))[..., -steps:, :] * target.half + target.home
        points = chain_frames(target.kin, q, jnp).points[..., -target.ends.shape[-2]:, :]
        err = jnp.sum((points - target.ends) ** 2, axis=(-1, -2, -3)) / (steps * END_SCALE**2)
    elif target.ends.ndim == last.ndim + 1:  # keypoints (Q, P, 3)
        points = chain_frames(target.kin, last, jnp).points[..., -target.ends.shape[-2]:, :]
        err = jnp.sum((points - target.ends) ** 2, axis=(-1, -2)) / END_SCALE**2
    else:
        err = jnp.sum((tool_points(target.kin, last) - target.ends) ** 2, axis=-1) / END_SCALE**2
    return jnp.sum(err * query_weight) / jnp.maximum(jnp.sum(query_weight), 1.0)


def centred_decoder(phi, mean):
    """Flat decoder parameters phi (..., in_dim * 8 + 8 + 8 * 98 + 98) with their hidden biases set to
    b1 = -mean W1 (mean (..., in_dim), the decoder's mean input): each hidden unit's boundary passes through the
    inputs' centre instead of the origin, so that it is active on part of the inputs whatever W1 draws (beyond
    the paper; :attr:`armfleet.meta.train.TrainConfig.centred_init`). NumPy, float32; W1 and the rest unchanged."""
    phi, mean = np.array(phi, np.float32), np.asarray(mean, np.float64)
    in_dim = mean.shape[-1]
    w1 = phi[..., :in_dim * HIDDEN].reshape(*phi.shape[:-1], in_dim, HIDDEN).astype(np.float64)
    phi[..., in_dim * HIDDEN:(in_dim + 1) * HIDDEN] = -np.einsum("...i,...ij->...j", mean, w1)
    return phi


def _centre_hypernet(params, mean):  # ours, AVI, blr: the generated decoders' centre, the output bias
    last = {**params["hypernet"][-1], "b": centred_decoder(params["hypernet"][-1]["b"], mean)}
    return {**params, "hypernet": [*params["hypernet"][:-1], last]}


def _centre_maml(params, mean):  # MAML: its one initial decoder phi_0
    return {**params, "phi": centred_decoder(params["phi"], mean)}


def _centre_versa(params, mean):  # VERSA: the decoder of [alpha, z]; z's mean is its prior's, 0
    mean = np.asarray(mean, np.float64)
    return {**params, "decoder": centred_decoder(params["decoder"], np.concatenate(
        [mean, np.zeros((*mean.shape[:-1], Z_DIM))], axis=-1))}


def _inner_lr(cfg: MethodConfig) -> dict:
    if cfg.meta_sgd:
        return {"inner_lr": jnp.full(n_params(), cfg.inner_lr, jnp.float32)}
    return {"inner_lr": jnp.asarray(cfg.inner_lr, jnp.float32)}  # strongly typed: one compilation of the step


def _init_encoder(key, cfg: MethodConfig) -> dict:
    return {"encoder": init_mlp(key, (SHOTS * OUT, *cfg.encoder, 2 * Z_DIM))}


def _init_hypernet(k_hyp, k_dec, cfg: MethodConfig) -> dict:
    hyper = init_mlp(k_hyp, (Z_DIM, *cfg.hypernet, n_params()), scale=0.1)
    hyper[-1]["b"] = init_decoder(k_dec)  # generated decoders start near a He-initialised one
    return {"hypernet": hyper}


def _latent(params, support: Support, key):
    out = mlp(params["encoder"], support.tau.reshape(-1))
    mean, log_var = out[:Z_DIM], jnp.clip(out[Z_DIM:], -10.0, 4.0)
    z = mean + jnp.exp(0.5 * log_var) * jax.random.normal(key, mean.shape)
    return z, mean, log_var


def encode_task(params, support: Support):
    """Mean and log-variance of q_psi(z | support) (the latent-space picture, Fig. 7)."""
    out = _encoder_out(params["encoder"], support.tau)
    return out[:Z_DIM], out[Z_DIM:]


@jax.jit  # one program, not a dozen eager ones per call (the same bits, tested): thousands of calls a run
def _encoder_out(encoder, tau):
    return mlp(encoder, tau.reshape(-1))


def inner_step(phi, lr, support: Support, first_order: bool = False, steps: int = 1):
    """theta = phi - lr * grad_phi L(phi, support), ``steps`` times; ``lr`` a scalar or one rate per parameter
    (938,) (Meta-SGD); ``first_order`` stops the gradient through grad L."""
    for _ in range(steps):
        grad = jax.grad(trajectory_loss)(phi, support.alpha, support.tau)
        if first_order:
            grad = jax.lax.stop_gradient(grad)
        phi = phi - lr * grad
    return phi


def _generated(params, support: Support, key, cfg=None):
    """phi = p_varphi(z), z ~ q_psi(z | support), and KL(q_psi || N(0, I))."""
    z, mean, log_var = _latent(params, support, key)
    return mlp(params["hypernet"], z), gaussian_kl(mean, log_var)


# ----------------------------------------------------------------------------------------- the methods
# Every init splits its key into (encoder, hypernetwork, decoder) keys, and each part uses its own one: the same
# key gives every method the same encoder, and the initialisations of the first release are kept bit for bit.
def _ours_init(key, cfg):
    k_enc, k_hyp, k_dec = jax.random.split(key, 3)
    return {**_init_encoder(k_enc, cfg), **_init_hypernet(k_hyp, k_dec, cfg), **_inner_lr(cfg)}


def _ours_adapt(params, support, key, cfg):
    phi, kl = _generated(params, support, key, cfg)
    return inner_step(phi, params["inner_lr"], support, cfg.first_order, cfg.inner_steps), kl


def _maml_init(key, cfg):
    return {"phi": init_decoder(jax.random.split(key, 3)[2]), **_inner_lr(cfg)}


def _maml_adapt(params, support, key, cfg):
    return inner_step(params["phi"], params["inner_lr"], support, cfg.first_order, cfg.inner_steps), jnp.zeros(())


def _versa_init(key, cfg):
    k_enc, _, k_dec = jax.random.split(key, 3)
    return {**_init_encoder(k_enc, cfg), "decoder": init_decoder(k_dec, ALPHA_DIM + Z_DIM)}


def _versa_adapt(params, support, key, cfg):
    z, mean, log_var = _latent(params, support, key)
    return z, gaussian_kl(mean, log_var)


def _versa_predict(params, state, alpha, cfg):
    z = jnp.broadcast_to(state, alpha.shape[:-1] + (Z_DIM,))
    return decode(params["decoder"], jnp.concatenate([alpha, z], axis=-1))


def _avi_init(key, cfg):
    k_enc, k_hyp, k_dec = jax.random.split(key, 3)
    return {**_init_encoder(k_enc, cfg), **_init_hypernet(k_hyp, k_dec, cfg)}


def _decoder_predict(params, state, alpha, cfg):
    return decode(state, alpha)


def _blr_init(key, cfg):
    """ours' parameters (the same bits for the same key) and the two calibrated ones."""
    return {**_ours_init(key, cfg), "log_ratio": jnp.asarray(0.0, jnp.float32),
            "log_noise": jnp.full(OUT, -4.0, jnp.float32)}


def _features(w1, b1, alpha):
    """[relu(alpha W1 + b1), 1] (..., 9): the decoder's last-layer inputs."""
    h = jax.nn.relu(alpha @ w1 + b1)
    return jnp.concatenate([h, jnp.ones(h.shape[:-1] + (1,), h.dtype)], axis=-1)


def blr_gram(w1, b1, support: Support, log_ratio, weights=None):
    """G = rho I + H^T H (9, 9) of :func:`blr_posterior`: H the support set's last-layer inputs under the first
    layer (w1, b1), rho = exp(log_ratio); ``weights`` (K, 1) of 0 or 1 leave demonstrations out (their rows of H
    zeroed). Returns (G, H)."""
    from armfleet.models.decoder import HIDDEN

    h = _features(w1, b1, support.alpha)  # (K, 9)
    if weights is not None:
        h = h * weights
    return jnp.exp(log_ratio) * jnp.eye(HIDDEN + 1) + h.T @ h, h


def blr_posterior(phi, support: Support, log_ratio, weights=None):
    """The exact Gaussian posterior of the decoder's last layer given the support set (method ``blr``).

    The decoder is tau = [h(alpha), 1] W, h(alpha) = relu(alpha W1 + b1) (8 features), W = [W2; b2] (9 x 98):
    linear in W. Output column j has the prior W_j ~ N(W0_j, (sigma_j^2 / rho) I), W0 the last layer of phi
    (for blr: ours' adapted decoder, p_varphi(z) after the gradient step), and the likelihood
    tau_kj ~ N(H_k W_j, sigma_j^2) of the K support trajectories (H: K x 9). Conjugacy gives the posterior
    W_j ~ N(M_j, sigma_j^2 G^{-1}) with, for every column,

        G = rho I + H^T H,      M = G^{-1} (rho W0 + H^T T)                         (ridge toward W0)

    and the predictive tau_j(alpha) ~ N(h(alpha) M_j, sigma_j^2 (1 + h(alpha) G^{-1} h(alpha)^T)).
    The mean depends on the prior-to-noise ratio rho = exp(log_ratio) only; the noise scales sigma_j (98,)
    set the spread (:func:`blr_predictive_nll` learns them). Differentiable: rho is meta-learned through it.

    M is computed in its equal K x K form (the push-through identity G^{-1} H^T = H^T (rho I + H H^T)^{-1}):

        M = W0 + H^T (rho I + H H^T)^{-1} (T - H W0).

    G's condition number grows as 1 / rho (H^T H has rank K - 1 or K of 9), and in float32 the 9 x 9 form
    missed the float64 mean by up to 10% of the leave-one-out miss at blr's weakest ratio (RATIO_FLOOR), which
    moved :func:`blr_task_ratio`'s choice on 2 of the README example's 6 support sets (an experiment: the
    README's Results section). rho I + H H^T stays as well conditioned as H H^T; where a demonstration is
    repeated (fewer than 5, cycled by the encoder) its one ill-conditioned direction is the difference of two
    equal rows, which H^T maps to zero. Returns the posterior mean parameters theta (938,) (W1, b1 as
    generated, [W2; b2] = M) and G (9, 9), the posterior's precision up to sigma_j^2.
    """
    from armfleet.models.decoder import unflatten

    w1, b1, w2, b2 = unflatten(phi)
    g, h = blr_gram(w1, b1, support, log_ratio, weights)
    w0 = jnp.concatenate([w2, b2[None]], axis=0)  # (9, 98)
    resid = support.tau - h @ w0  # (K, 98)
    if weights is not None:  # a left-out demonstration: its row of H is zero, and so is its residual
        resid = resid * weights
    dual = jnp.exp(log_ratio) * jnp.eye(h.shape[0], dtype=h.dtype) + h @ h.T  # (K, K)
    m = w0 + h.T @ spd_solve(dual, resid)
    theta = jnp.concatenate([w1.ravel(), b1, m[:-1].ravel(), m[-1]])
    return theta, g


def blr_sample(theta, g, log_noise, key):
    """One draw of the decoder from the posterior N(M_j, sigma_j^2 G^{-1}) of :func:`blr_posterior`."""
    from armfleet.models.decoder import HIDDEN, unflatten

    w1, b1, w2, b2 = unflatten(theta)
    chol = cholesky(g)  # G = L L^T, so L^{-T} eps has covariance G^{-1}
    eps = jax.random.normal(key, (HIDDEN + 1, OUT), theta.dtype)
    dw = solve_upper(chol.T, eps) * jnp.exp(0.5 * log_noise)
    return jnp.concatenate([w1.ravel(), b1, (w2 + dw[:-1]).ravel(), b2 + dw[-1]])


def blr_predictive_nll(theta, g, log_noise, support: Support, query: Support, query_weight):
    """Negative log predictive density of the query under the posterior of :func:`blr_posterior`, per output,
    up to a constant: mean_kj [r_kj^2 / v_kj + log v_kj] / 2, v_kj = sigma_j^2 (1 + h_k G^{-1} h_k^T).
    Everything but the noise scales is held fixed (stop_gradient): this term calibrates the spread and leaves
    the posterior mean to the trajectory loss."""
    from armfleet.models.decoder import decode, unflatten

    theta, g = jax.lax.stop_gradient(theta), jax.lax.stop_gradient(g)
    w1, b1, _, _ = unflatten(theta)
    h = _features(w1, b1, query.alpha)  # (Q, 9)
    lev = jnp.sum(h * spd_solve(g, h.T).T, axis=-1)  # h G^{-1} h^T (Q,)
    v = jnp.exp(log_noise)[None] * (1.0 + lev)[:, None]  # (Q, 98)
    r2 = (decode(theta, query.alpha) - query.tau) ** 2
    nll = 0.5 * jnp.mean(r2 / v + jnp.log(v), axis=-1)
    return jnp.sum(nll * query_weight) / jnp.maximum(jnp.sum(query_weight), 1.0)


def blr_noise_scale(theta, support: Support, log_ratio, log_noise):
    """kappa, the task's own scale of the noise variances, from its K demonstrations (empirical Bayes; beyond a
    fixed sigma_j, whose region is as narrow on a platform never seen as on the training robots).

    Under the model of :func:`blr_posterior` the support's targets of column j are T_j ~ N(H W0_j, kappa
    sigma_j^2 C), C = I + H H^T / rho (K x K), with kappa = 1 on the training robots. The maximum-likelihood
    kappa over all K x 98 targets, with r_j = T_j - H W0_j, is

        kappa = sum_j r_j^T C^{-1} r_j / sigma_j^2 / (98 K),

    about 1 where the prior is right and larger where the demonstrations disagree with it. The posterior
    mean's residuals are r'_j = T_j - H M_j = C^{-1} r_j (push-through identity), so r_j^T C^{-1} r_j =
    r'_j^T C r'_j: kappa from the posterior mean theta (938,) alone. Returns a scalar (floored at 1e-6)."""
    from armfleet.models.decoder import decode, unflatten

    w1, b1, _, _ = unflatten(theta)
    h = _features(w1, b1, support.alpha)  # (K, 9)
    c = jnp.eye(h.shape[0], dtype=h.dtype) + h @ h.T / jnp.exp(log_ratio)
    r = support.tau - decode(theta, support.alpha)  # (K, 98)
    q = jnp.sum(r * (c @ r), axis=0)  # r'_j^T C r'_j (98,)
    return jnp.maximum(jnp.mean(q / jnp.exp(log_noise)) / h.shape[0], 1e-6)


#: blr's per-task ratio search (:func:`blr_task_ratio`): RATIO_STEPS log-ratios from the calibrated one down in
#: steps of RATIO_STEP; none below RATIO_FLOOR (rho = 3e-4: G = rho I + H^T H, which blr's draws and predictive
#: variances factorise, is then as ill-conditioned as float32 allows, and the posterior mean, computed in its
#: better-conditioned K x K form, has converged to the least change of W0 that interpolates the demonstrations)
RATIO_STEP, RATIO_STEPS, RATIO_FLOOR = 0.5, 25, -8.0


def _leave_one_out(phi, support: Support, log_ratio):
    """The posteriors of :func:`blr_posterior` given all demonstrations but one: for each i of the K, the mean
    parameters theta (K, 938) and the Gram matrix G (K, 9, 9) with demonstration i's row of H zeroed."""
    k = support.alpha.shape[0]
    weights = (jnp.arange(k)[:, None] != jnp.arange(k)[None]).astype(support.tau.dtype)[..., None]  # (K, K, 1)
    return jax.vmap(lambda w: blr_posterior(phi, support, log_ratio, weights=w))(weights)


def blr_loo_miss(phi, support: Support, log_ratio):
    """The leave-one-out task-space miss (m) of the posterior mean at ratio exp(log_ratio): for each of the K
    demonstrations, the posterior of :func:`blr_posterior` given the other K - 1 predicts its last command q'_i,
    and the miss is the distance between the tool points of q'_i and of the demonstrated q_i through the robot's
    nominal description (``support.nominal``), mean over i:

        miss = mean_i || FK_nom(q'_i) - FK_nom(q_i) ||.

    Task space, not joint space: a 7-joint arm reaches a point in many postures, and the joint-space version
    prefers the weakest prior whether or not it reaches better (measured, the README's reaching section). The
    nominal description is the user's URDF: it maps joint differences to tool-point differences well even where
    its link lengths are a few percent off, as the difference of two nearby postures under the same model. Only
    the last layer's step leaves demonstration i out: the prior phi, ours' adaptation, saw all K, which favours
    the prior (a higher ratio)."""
    thetas, _ = _leave_one_out(phi, support, log_ratio)
    miss = jax.vmap(lambda theta, alpha, tau: nominal_miss(theta, alpha, tau, support.nominal))
    return jnp.mean(miss(thetas, support.alpha, support.tau))


def nominal_miss(theta, alpha, tau, nominal: Nominal):
    """The distance (m) between the tool points, through the ``nominal`` description, of the last command that
    the decoder theta (938,) predicts for alpha (6,) and of the demonstrated trajectory tau (98,)'s last one."""
    from armfleet.robots.kinematics import tool_points

    q_pred = decode(theta, alpha)[-7:] * nominal.half + nominal.home
    q_demo = tau[-7:] * nominal.half + nominal.home
    return jnp.linalg.norm(tool_points(nominal.kin, q_pred) - tool_points(nominal.kin, q_demo))


def blr_loo_noise_scale(phi, support: Support, log_ratio, log_noise):
    """kappa from the demonstrations left out one at a time (beyond :func:`blr_noise_scale`, which trusts the
    model's prior variance): the mean squared standardised residual of each demonstration under the posterior
    predictive given the other K - 1,

        kappa = mean_ij (tau_ij - h_i M^(-i)_j)^2 / (sigma_j^2 (1 + h_i G_(-i)^{-1} h_i^T)),

    1 where the predictive spread is right for the robot's own demonstrations, larger where it is too narrow.
    The scale where blr's ratio was chosen for the task (:func:`blr_task_ratio`): at a weak prior the residual
    form finds the demonstrations fitted and the region narrow, though the left-out ones say otherwise.
    Returns a scalar (floored at 1e-6)."""
    from armfleet.models.decoder import unflatten

    w1, b1, _, _ = unflatten(phi)
    h = _features(w1, b1, support.alpha)  # (K, 9)
    thetas, grams = _leave_one_out(phi, support, log_ratio)

    def one(theta, g, h_i, alpha, tau):
        lev = h_i @ spd_solve(g, h_i[:, None])[:, 0]
        r2 = (decode(theta, alpha) - tau) ** 2
        return jnp.mean(r2 / (jnp.exp(log_noise) * (1.0 + lev)))

    return jnp.maximum(jnp.mean(jax.vmap(one)(thetas, grams, h, support.alpha, support.tau)), 1e-6)


def blr_task_ratio(params, phi, support: Support):
    """blr's log prior-to-noise ratio for one task: the calibrated one, or, where the support set carries the
    robot's nominal description, the value of the grid from the calibrated one downward (RATIO_STEP,
    RATIO_STEPS, RATIO_FLOOR) with the least leave-one-out miss (:func:`blr_loo_miss`).

    Only downward: the ratio calibrated on the training robots is the strongest prior the meta-training
    justifies (there the prior, ours' adapted decoder, is at its best); a new robot's demonstrations can only
    show that it deserves less, as on a platform never seen (scenario c), where the calibrated ratio keeps the
    posterior near a prior that is centimetres off."""
    cal = params["log_ratio"]
    if support.nominal is None:
        return cal
    grid = jnp.minimum(cal, jnp.maximum(cal - RATIO_STEP * jnp.arange(RATIO_STEPS, dtype=cal.dtype), RATIO_FLOOR))
    miss = jax.vmap(lambda g: blr_loo_miss(phi, support, g))(grid)
    return grid[jnp.argmin(miss)]


#: blr's task-space step (:func:`blr_task_space`): the noise scale (m) of its task-space observations and its
#: Gauss-Newton iterations. 3 mm: the step's mean error was 0.45 / 0.46 / 0.49 cm at 2 / 3 / 5 mm (scenario b,
#: 3 training seeds, benchmarks/blr_task_space.py), so the value is not a fit to the test robots
TASK_NOISE, TASK_ITERS = 3e-3, 5
#: the task-space step's relative damping mu (:func:`blr_task_space`)
DAMPING = 1e-3
#: the last waypoint's 7 outputs of the decoder's 98, which the task-space step refits
_LAST = slice(OUT - 7, OUT)


def _last_layer(theta):
    """(W1, b1, W (9, 98) = [W2; b2]) of a flat decoder theta (938,)."""
    from armfleet.models.decoder import unflatten

    w1, b1, w2, b2 = unflatten(theta)
    return w1, b1, jnp.concatenate([w2, b2[None]], axis=0)


def _with_last_layer(w1, b1, w):
    return jnp.concatenate([w1.ravel(), b1, w[:-1].ravel(), w[-1]])


@functools.partial(jax.jit, static_argnames=("iters",))  # one program, where the adaptation around it runs eagerly
def blr_task_space(theta, g, log_noise, nominal: Nominal, workspace: Workspace, noise: float = TASK_NOISE,
                   iters: int = TASK_ITERS):
    """blr's task-space step (beyond the paper): the posterior of the last waypoint's outputs given, besides the
    demonstrations, that the robot's description says where each workspace goal is.

    Model. The last waypoint's 7 normalised outputs are y(alpha) = h(alpha) W_L, W_L (9 x 7) the last 7 columns
    of the last layer, vec(W_L) = w (63,) ordered (feature i, joint j). Prior: the posterior of
    :func:`blr_posterior`, column j ~ N(M_j, sigma_j^2 G^{-1}), so w ~ N(w0, P0^{-1}) with P0 = G (x) diag(1 /
    sigma^2). Observations: for each workspace goal x_m with latent alpha_m,

        x_m = FK(home + half * y(alpha_m)) + e_m,      e_m ~ N(0, s^2 I_3),

    FK the tool point of the description (``nominal``, calibrated to the demonstrations' measured end positions
    where the caller has them). FK is not linear, so the posterior mode is found by Gauss-Newton: linearised at
    the current w, FK(q(w + dw)) ~ FK(q(w)) + A_m dw with A_m = h_m (x) (J_m diag(half)) (3 x 63), J_m the
    description's Jacobian, and each iteration solves

        (P0 + sum_m A_m^T A_m / s^2) w' = P0 w0 + sum_m A_m^T (x_m - FK(q(w)) + A_m w) / s^2.

    Each step is damped (Levenberg-Marquardt: Lambda + mu diag(Lambda) on the left, the gradient on the right,
    mu = DAMPING), which leaves the fixed point, the posterior mode w*, as it is and keeps float32's Cholesky of a
    system whose scaled condition reaches 1e6 finite (measured: undamped, NaN on robots of scenario c). The
    Laplace posterior is N(w*, Lambda^{-1}), Lambda the left-hand side at w* (drawn from through the same
    scaling with a relative jitter of DAMPING, the draws' covariance (Lambda + mu diag(Lambda))^{-1}). The other
    91 outputs keep :func:`blr_posterior`'s. Returns the decoder theta' (938,) with W_L = w*, Lambda (63, 63), and the
    task-space noise variance that the fit leaves per coordinate, s_hat^2 = sum_m |x_m - FK(q(w*))|^2 /
    (3M - 63) (m^2): the part of the predictive region that the draws of W do not carry (8 features of alpha
    cannot fit every goal), so the end position's 90% region is the draws' spread plus s_hat^2 I
    (:func:`end_noise`)."""
    from armfleet.robots.kinematics import tool_points

    w1, b1, w = _last_layer(theta)
    n_feat, n_joint = w.shape[0], OUT - _LAST.start
    h = _features(w1, b1, workspace.alpha)  # (M, 9)
    p0 = jnp.kron(g, jnp.diag(jnp.exp(-log_noise[_LAST])))  # (63, 63)
    w0 = w[:, _LAST].reshape(-1)

    def fk(y):
        return tool_points(nominal.kin, y * nominal.half + nominal.home)

    def linearised(x):
        y = h @ x.reshape(n_feat, n_joint)  # (M, 7)
        jac = jax.vmap(jax.jacfwd(fk))(y)  # (M, 3, 7): d tool / d normalised output
        a = jax.vmap(lambda h_m, j_m: jnp.kron(h_m[None], j_m))(h, jac).reshape(-1, n_feat * n_joint)
        return a, (workspace.goals - fk(y)).reshape(-1)

    def iteration(_, x):  # Levenberg-Marquardt: the Gauss-Newton step, damped by DAMPING diag(Lambda)
        a, r = linearised(x)
        lam = p0 + a.T @ a / noise ** 2
        grad = p0 @ (x - w0) - a.T @ r / noise ** 2
        return x - _scaled_solve(lam + DAMPING * jnp.diag(jnp.diagonal(lam)), grad)

    x = jax.lax.fori_loop(0, iters, iteration, w0)  # one compiled iteration (with the 63 x 63 solve's loop)
    a, r = linearised(x)
    lam = p0 + a.T @ a / noise ** 2
    s2 = jnp.sum(r ** 2) / (r.shape[0] - x.shape[0])
    return _with_last_layer(w1, b1, w.at[:, _LAST].set(x.reshape(n_feat, n_joint))), lam, s2


def _scaled_solve(lam, b):
    """x with lam x = b, lam (n, n) symmetric positive definite, by Cholesky of D lam D, D = diag(lam)^(-1/2):
    lam's diagonal spans orders of magnitude (a weak prior beside goals of 3 mm noise), which float32's Cholesky
    of lam itself does not survive (measured: NaN on a robot of scenario c)."""
    d = jax.lax.rsqrt(jnp.diagonal(lam))
    return d * spd_solve(lam * d[:, None] * d[None], (b * d)[:, None])[:, 0]


@jax.jit  # one program: eagerly, its scaling, Cholesky and solve were dozens of small compilations per process
def _scaled_cholesky_draw(lam, eps):
    """A draw (n,) of N(0, lam'^{-1}), lam' = lam + DAMPING diag(lam), from standard normals eps (n,), through the
    scaled Cholesky of :func:`_scaled_solve`: D lam' D = L L^T gives lam'^{-1} = D L^{-T} L^{-1} D."""
    lam = lam + DAMPING * jnp.diag(jnp.diagonal(lam))
    d = jax.lax.rsqrt(jnp.diagonal(lam))
    return d * solve_upper(cholesky(lam * d[:, None] * d[None]).T, eps[:, None])[:, 0]


def _task_space(support: Support) -> bool:
    return support.workspace is not None and support.nominal is not None


def _blr_new_robot(params, support, key, cfg):
    """ours' adaptation with z ~ q(z | support) (the key), then blr's posterior: (theta, G, log noise (98,))."""
    phi, kl = _ours_adapt(params, support, key, cfg)
    log_ratio = blr_task_ratio(params, phi, support)
    theta, g = blr_posterior(phi, support, log_ratio)
    if support.nominal is None:
        log_noise = _task_log_noise(params, theta, support)
    else:  # a new robot: the ratio and the noise scale both from the demonstrations left out one at a time
        log_noise = params["log_noise"] + jnp.log(blr_loo_noise_scale(phi, support, log_ratio, params["log_noise"]))
    return theta, g, log_noise, kl


def _blr_adapt(params, support, key, cfg):
    """The posterior mean given z ~ q(z | support) (the key's first half, as in :func:`_blr_sample`), the prior
    centred at ours' adapted decoder, at the task's ratio (:func:`blr_task_ratio`); then, where the support set
    carries the description and a workspace, the task-space step's mode (:func:`blr_task_space`)."""
    k_z, _ = jax.random.split(key)
    theta, g, log_noise, kl = _blr_new_robot(params, support, k_z, cfg)
    if _task_space(support):
        theta = blr_task_space(theta, g, log_noise, support.nominal, support.workspace)[0]
    return theta, kl


def _blr_sample(params, support, key, cfg):
    """A sampled policy: z ~ q(z | support) and ours' step, then the decoder ~ the exact posterior given both
    (and, with the task-space step, its last waypoint's outputs ~ that step's Laplace posterior)."""
    k_z, k_w = jax.random.split(key)
    theta, g, log_noise, kl = _blr_new_robot(params, support, k_z, cfg)
    if not _task_space(support):
        return blr_sample(theta, g, log_noise, k_w), kl
    k_w, k_l = jax.random.split(k_w)
    theta, lam, _ = blr_task_space(theta, g, log_noise, support.nominal, support.workspace)
    w1, b1, w = _last_layer(blr_sample(theta, g, log_noise, k_w))
    _, _, mode = _last_layer(theta)
    dx = _scaled_cholesky_draw(lam, jax.random.normal(k_l, (lam.shape[0],), theta.dtype))  # cov. Lambda^{-1}
    return _with_last_layer(w1, b1, w.at[:, _LAST].set(mode[:, _LAST] + dx.reshape(mode.shape[0], -1))), kl


def _blr_end_noise(params, support, key, cfg):
    """The task-space noise variance s_hat^2 (m^2) of :func:`blr_task_space` at the posterior mean, 0 without the
    step."""
    if not _task_space(support):
        return jnp.zeros((), jnp.float32)
    k_z, _ = jax.random.split(key)
    theta, g, log_noise, _ = _blr_new_robot(params, support, k_z, cfg)
    return blr_task_space(theta, g, log_noise, support.nominal, support.workspace)[2]


def _task_log_noise(params, theta, support):
    """log(kappa sigma_j^2) (98,): the calibrated noise scales times the task's own :func:`blr_noise_scale`."""
    kappa = blr_noise_scale(theta, support, params["log_ratio"], params["log_noise"])
    return params["log_noise"] + jnp.log(kappa)


def _blr_aux(params, state, support, query, query_weight, cfg):
    """The predictive NLL of the adapted posterior mean ``state``; its Gram matrix is rebuilt from the state's own
    first layer (ours' stepped one) and the support set: no second pass through the encoder and hypernetwork."""
    from armfleet.models.decoder import unflatten

    w1, b1, _, _ = unflatten(state)
    g, _ = blr_gram(w1, b1, support, params["log_ratio"])
    log_noise = _task_log_noise(params, jax.lax.stop_gradient(state), support)
    return blr_predictive_nll(state, g, log_noise, support, query, query_weight)


class Method(NamedTuple):
    """One meta-learner as pure functions (Optax's init/update style): ``init(key, cfg) -> params``,
    ``adapt(params, support, key, cfg) -> (state, kl)``, ``predict(params, state, alpha, cfg) -> tau``.
    ``task_latent``: it encodes the support set into z (Fig. 7, out-of-distribution warnings);
    ``single_solution``: adapting gives one state whatever the key (MAML), so one sample is enough;
    ``sample``: draws one of the sampled policies (default: ``adapt``); ``aux_loss(params, state, support,
    query, query_weight, cfg)``: a term added to the outer loss, of the adapted state (default: none);
    ``train_adapt``: the adaptation meta-training differentiates through where it is not ``adapt``;
    ``calibrated``: parameters fitted after meta-training with every other one fixed, by the outer loss of
    ``adapt`` plus ``aux_loss`` (:func:`armfleet.meta.train.calibrate_runs`); during meta-training they are
    constant and ``aux_loss`` is not added; ``point``: its policy is ``adapt``'s one state (blr: the posterior
    mean), and the ``sample`` draws only give its predictive region (their end positions' spread);
    ``trained_as``: another method whose meta-training this one's is, bit for bit (the same init bits for the
    shared parameters, loss and keys; its own parameters are the calibrated ones, constant until calibration),
    so a run of both trains once (:func:`armfleet.meta.train.meta_train_runs`' ``trained``);
    ``end_noise(params, support, key, cfg) -> m^2``: the variance per coordinate of the end position that the
    method predicts beyond its draws' spread (default: none; blr with its task-space step: what that step's fit
    leaves, :func:`blr_task_space`); ``compiled``: :func:`adapt_policies` and :func:`end_noise` run as one
    compiled program per shape (blr: its adaptation is thousands of small operations, the ratio's grid search,
    the leave-one-out posteriors and the task-space step, which run one by one compiled about 830 programs on a
    cold ``armfleet adapt``); the other methods adapt operation by operation, as their committed figures were
    made (compiled, the same maths gives other float roundings); ``centre(params, mean) -> params``: the initial
    params (one run's, or S runs' stacked, NumPy) with the decoder(s) they start from centred on the mean
    decoder input ``mean`` ((6,) or (S, 6)), :func:`centred_decoder`."""

    init: object
    adapt: object
    predict: object
    task_latent: bool
    single_solution: bool
    sample: object = None
    aux_loss: object = None
    train_adapt: object = None
    calibrated: tuple[str, ...] = ()
    point: bool = False
    trained_as: str | None = None
    end_noise: object = None
    compiled: bool = False
    centre: object = None


#: the registry of meta-learners: the paper's four, and ``blr`` (beyond the paper: ours, then a closed-form
#: Bayesian last-layer step, :func:`blr_posterior`)
REGISTRY: dict[str, Method] = {
    "ours": Method(_ours_init, _ours_adapt, _decoder_predict, task_latent=True, single_solution=False,
                   centre=_centre_hypernet),
    "maml": Method(_maml_init, _maml_adapt, _decoder_predict, task_latent=False, single_solution=True,
                   centre=_centre_maml),
    "versa": Method(_versa_init, _versa_adapt, _versa_predict, task_latent=True, single_solution=False,
                    centre=_centre_versa),
    "avi": Method(_avi_init, _generated, _decoder_predict, task_latent=True, single_solution=False,
                  centre=_centre_hypernet),
    "blr": Method(_blr_init, _blr_adapt, _decoder_predict, task_latent=True, single_solution=False,
                  sample=_blr_sample, aux_loss=_blr_aux, train_adapt=_ours_adapt,
                  calibrated=("log_ratio", "log_noise"), point=True, trained_as="ours",
                  end_noise=_blr_end_noise, compiled=True, centre=_centre_hypernet),
}


def init(key: jax.Array, cfg: MethodConfig) -> dict:
    """Meta-parameters of ``cfg.method``."""
    return REGISTRY[cfg.method].init(key, cfg)


def adapt(params: dict, support: Support, key: jax.Array, cfg: MethodConfig):
    """Task state (theta (938,) or z (2,)) and KL term for one support set and one latent sample."""
    return REGISTRY[cfg.method].adapt(params, support, key, cfg)


def predict(params: dict, state: jax.Array, alpha: jax.Array, cfg: MethodConfig) -> jax.Array:
    """Normalised trajectories (..., 98) for alpha (..., 6) under an adapted state."""
    return REGISTRY[cfg.method].predict(params, state, alpha, cfg)


def task_loss(params, support: Support, query: Support, query_weight, key, cfg: MethodConfig, beta: float,
              end: EndTarget | None = None, end_weight: float = 0.0, calibrating: bool = False):
    """Outer loss of one task: L(adapted, query) + beta KL (Eq. 4; MAML's Eq. 3 has no KL), plus
    ``end_weight`` x :func:`end_loss` where ``end`` is given (beyond the paper). ``calibrating``: the loss that
    fits a method's ``calibrated`` parameters after meta-training (its ``adapt`` and ``aux_loss``); otherwise
    the meta-training loss (its ``train_adapt`` where it has one)."""
    m = REGISTRY[cfg.method]
    state, kl = (m.adapt if calibrating or m.train_adapt is None else m.train_adapt)(params, support, key, cfg)
    pred = predict(params, state, query.alpha, cfg)
    err = jnp.mean((pred - query.tau) ** 2, axis=-1)
    loss = jnp.sum(err * query_weight) / jnp.maximum(jnp.sum(query_weight), 1.0) + beta * kl
    if end is not None:
        loss = loss + end_weight * end_loss(pred, query_weight, end)
    if m.aux_loss is not None and (calibrating or not m.calibrated):
        loss = loss + m.aux_loss(params, state, support, query, query_weight, cfg)
    return loss


def support_loss(params, state, support: Support, cfg: MethodConfig):
    err = jnp.mean((predict(params, state, support.alpha, cfg) - support.tau) ** 2, axis=-1)
    return jnp.mean(err)


def decode_many(phis, alpha) -> np.ndarray:
    """Normalised trajectories (S, G, 98) of S plain decoders phis (S, 938) for latents alpha (G, 6)."""
    return np.asarray(_decode_many(jnp.asarray(phis), jnp.asarray(alpha, jnp.float32)))


def predict_many(params, states, alpha, cfg: MethodConfig) -> np.ndarray:
    """Normalised trajectories (S, G, 98) of S adapted states (S, ...) for latents alpha (G, 6), as NumPy."""
    return np.asarray(_predict_many(params, states, jnp.asarray(alpha, jnp.float32), cfg))


# jitted: one program per shape where eagerly each of a decoder's operations was one (the same bits, tested)
@jax.jit
def _decode_many(phis, alpha):
    return jax.vmap(lambda p: decode(p, alpha))(phis)


@functools.partial(jax.jit, static_argnames=("cfg",))
def _predict_many(params, states, alpha, cfg: MethodConfig):
    return jax.vmap(lambda s: predict(params, s, alpha, cfg))(states)


def adapt_samples(params: dict, support: Support, key: jax.Array, cfg: MethodConfig, n: int = 20):
    """n adapted states (n, ...) and their support losses (n,): the j = 20 sampled policies of Sec. V-C.
    MAML has one solution: n copies of it."""
    keys = jax.random.split(key, n)
    draw = REGISTRY[cfg.method].sample or REGISTRY[cfg.method].adapt
    states, _ = jax.vmap(lambda k: draw(params, support, k, cfg))(keys)
    losses = jax.vmap(lambda s: support_loss(params, s, support, cfg))(states)
    return states, losses


def end_noise(params: dict, support: Support, key: jax.Array, cfg: MethodConfig) -> float:
    """The variance (m^2, per coordinate) of the end position beyond the spread of the method's draws, for the
    key ``adapt`` takes (:attr:`Method.end_noise`; 0 where the method has none): the predictive region of the
    end position is the draws' Gaussian widened by it (:func:`armfleet.eval.metrics.coverage90`)."""
    m = REGISTRY[cfg.method]
    if m.end_noise is None:
        return 0.0
    return float((_end_noise_compiled if m.compiled else m.end_noise)(params, support, key, cfg))


@functools.partial(jax.jit, static_argnames=("cfg",))
def _end_noise_compiled(params, support: Support, key, cfg: MethodConfig):
    return REGISTRY[cfg.method].end_noise(params, support, key, cfg)


def adapt_policies(params: dict, support: Support, key: jax.Array, cfg: MethodConfig, n: int = 20):
    """The adapted policies (P, ...) with their support losses (P,), and the draws (n, ...) whose spread is the
    model's own uncertainty: for most methods both are the n sampled states of :func:`adapt_samples`; for a
    ``point`` method (blr) the policy is ``adapt``'s one state (the posterior mean) and the draws its n samples.
    One compiled program for a ``compiled`` method (:class:`Method`)."""
    if REGISTRY[cfg.method].compiled:
        return _adapt_policies_compiled(params, support, key, cfg, n)
    return _adapt_policies(params, support, key, cfg, n)


def _adapt_policies(params: dict, support: Support, key: jax.Array, cfg: MethodConfig, n: int):
    draws, losses = adapt_samples(params, support, key, cfg, n)
    if not REGISTRY[cfg.method].point:
        return draws, losses, draws
    state = jax.tree_util.tree_map(lambda a: a[None], adapt(params, support, key, cfg)[0])
    return state, jax.vmap(lambda s: support_loss(params, s, support, cfg))(state), draws


_adapt_policies_compiled = functools.partial(jax.jit, static_argnames=("cfg", "n"))(_adapt_policies)


__all__ = ["EndTarget", "END_SCALE", "end_loss",
           "METHODS", "MethodConfig", "Support", "adapt", "adapt_policies", "adapt_samples", "encode_task", "init",
           "inner_step",
           "predict", "predict_many", "support_loss", "task_loss", "trajectory_loss", "REGISTRY", "Method",
           "blr_loo_miss", "blr_loo_noise_scale", "blr_noise_scale", "blr_posterior", "blr_predictive_nll",
           "blr_sample", "blr_task_ratio", "blr_task_space", "decode_many", "end_noise", "Nominal", "Workspace"]
