"""A trained meta-model adapted to one robot from a few demonstrations, and acting with it.

A *meta-model directory* is either an ``armfleet reproduce`` run (its scenario (b) model of ``ours``, trained on
every platform) or an ``armfleet meta-train`` output (which records its VAE and sub-policy directories).
An *adapted policy directory* (``armfleet adapt``) holds ``policy.safetensors`` (the meta-parameters, the kept
adapted states and the sub-policy), ``config.json``, ``robot.json`` and ``summary.json``.
"""

from __future__ import annotations

import dataclasses
import json
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from armfleet.checkpoint import load_checkpoint, read_config, save_checkpoint
from armfleet.data.targets import TargetConfig, sample_targets
from armfleet.errors import FileFormatError
from armfleet.eval.metrics import predict_many
from armfleet.io import read_json
from armfleet.meta.latents import consistent_latents
from armfleet.meta.methods import MethodConfig, Support, adapt_samples, encode_task, init
from armfleet.models.normalize import denormalize, normalize
from armfleet.policy.reference import Reference, load_policy, load_vae
from armfleet.policy.subpolicy import features, init_policy, policy_mean
from armfleet.robots.robot import Robot

SAMPLES = 20
MATCH_WARNING_M = 0.02


@dataclasses.dataclass(frozen=True, eq=False)
class MetaModel:
    method: MethodConfig
    params: dict
    vae: dict
    ref: Reference
    policy: dict
    box: tuple[np.ndarray, np.ndarray]
    train_latents: np.ndarray | None


def _method_config(d: dict) -> MethodConfig:
    return MethodConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def load_model(directory: str | Path) -> MetaModel:
    directory = Path(directory)
    if (directory / "units").is_dir():  # an `armfleet reproduce` run
        ck = directory / "units" / "b" / "ours" / "model"
        if not (ck / "config.json").exists():
            raise FileFormatError(f"{str(directory)!r} has no scenario (b) model of ours yet: let the run finish")
        cfg = read_config(ck, kind="meta-runs")
        method = _method_config(cfg["method"])
        template = jax.vmap(lambda k: init(k, method))(jax.random.split(jax.random.PRNGKey(0), len(cfg["splits"])))
        params = jax.tree_util.tree_map(lambda a: jnp.asarray(a[0]), load_checkpoint(ck, template, kind="meta-runs"))
        vae_dir, pol_dir = directory / "vae", directory / "policy"
        latents = read_json(directory / "units" / "b" / "ours" / "eval.json", what="unit result")["latents"]
        train_z = np.asarray(next(iter(latents.values()))["train"]) if latents else None
        run_cfg = read_json(directory / "config.json", what="run config")["data"]["targets"]
    else:
        cfg = read_config(directory, kind="meta")
        method = _method_config(cfg["method"])
        params = jax.tree_util.tree_map(jnp.asarray, load_checkpoint(directory, init(jax.random.PRNGKey(0), method),
                                                                     kind="meta"))
        if not cfg.get("policy_dir"):
            raise FileFormatError(f"meta-model {str(directory)!r} records no sub-policy: rerun `armfleet meta-train` "
                                  "with --policy DIR")
        vae_dir, pol_dir = Path(cfg["vae_dir"]), Path(cfg["policy_dir"])
        train_z = np.asarray(cfg["train_latents"]) if cfg.get("train_latents") else None
        run_cfg = cfg["targets"]
    vae, ref = load_vae(vae_dir)
    policy, _ = load_policy(pol_dir)
    box = (np.asarray(run_cfg["center"], float), np.asarray(run_cfg["half_extents"], float))
    return MetaModel(method, params, vae, ref, policy, box, train_z)


def _five(alpha, tau) -> Support:
    """The meta-learners' encoder takes exactly 5 demonstrations: the first 5, or all repeated cyclically."""
    idx = np.arange(5) % len(alpha)
    return Support(jnp.asarray(alpha[idx], jnp.float32), jnp.asarray(tau[idx], jnp.float32))


def adapt_robot(model: MetaModel, robot: Robot, joints, ends, *, key: jax.Array, keep: str = "best"):
    """Adapt to ``robot`` from demonstrations joints (K, 14, 7) / ends (K, 3). Returns (states, summary)."""
    alpha, match = consistent_latents(ends, model.ref.end_positions, model.ref.tau, model.vae)
    if match.max() > MATCH_WARNING_M:
        warnings.warn(f"demonstration {int(np.argmax(match))} ends {match.max() * 100:.1f} cm from every reference "
                      "trajectory: it lies outside the workspace the model was trained on", stacklevel=2)
    if len(alpha) != 5:
        warnings.warn(f"{len(alpha)} demonstrations: the task encoder takes 5, so "
                      + ("the first 5 are used" if len(alpha) > 5 else "they are repeated to 5"), stacklevel=2)
    tau = normalize(robot, joints)
    support = _five(alpha, tau)
    n = 1 if model.method.method == "maml" else SAMPLES
    states, losses = adapt_samples(model.params, support, key, model.method, n)
    losses = np.asarray(losses)
    best = int(np.argmin(losses))
    # per-demonstration fit of the kept solution
    fit = predict_many(model.params, jax.tree_util.tree_map(lambda s: s[best:best + 1], states), alpha, model.method)[0]
    fit_q = np.clip(denormalize(robot, fit), robot.lower, robot.upper)
    summary = {
        "method": model.method.method,
        "demonstrations": int(len(alpha)),
        "samples": n,
        "kept": keep,
        "support_loss": losses.tolist(),
        "per_demo": [{"joint_rms_rad": float(np.sqrt(np.mean((fit_q[k] - joints[k]) ** 2))),
                      "end_error_m": float(np.linalg.norm(robot.fk(fit_q[k, -1]) - ends[k])),
                      "match_distance_m": float(match[k])} for k in range(len(alpha))],
    }
    # the model's own uncertainty: spread of predicted end positions across the samples on probe goals
    probes = sample_targets(TargetConfig(count=20, center=tuple(model.box[0]), half_extents=tuple(model.box[1])),
                            key=jax.random.fold_in(key, 1))
    probe_q = _commands(model.params, model.method, model.policy, model.box, states, robot, probes)[..., -1, :]
    spread = robot.fk(probe_q).std(axis=0)  # (20, 3) over samples
    summary["end_spread_m"] = float(np.linalg.norm(spread, axis=-1).mean())
    warning = None
    if model.train_latents is not None and model.method.method in ("ours", "avi", "versa"):
        z = np.asarray(encode_task(model.params, support)[0])
        train = model.train_latents
        d = np.linalg.norm(train[:, None] - train[None], axis=-1)
        np.fill_diagonal(d, np.inf)
        typical = float(np.median(d.min(axis=1)))
        nearest = float(np.linalg.norm(train - z, axis=-1).min())
        summary["latent"] = {"z": z.tolist(), "nearest_training_distance": nearest,
                             "typical_training_spacing": typical}
        if nearest > 5 * typical:
            warning = (f"this robot looks out of the training distribution: its task latent is {nearest:.3g} from "
                       f"the nearest training robot (training robots are {typical:.3g} apart): expect larger errors")
    summary["warning"] = warning
    if keep == "best":
        states = jax.tree_util.tree_map(lambda s: s[best:best + 1], states)
    return states, summary


def _commands(params, method: MethodConfig, policy: dict, box, states, robot, goals) -> np.ndarray:
    """Joint commands (S, G, 14, 7) of S adapted states for goals (G, 3): goal -> sub-policy mean -> decoder."""
    center, half = (jnp.asarray(b, jnp.float32) for b in box)
    alpha = np.asarray(policy_mean(policy, features(jnp.asarray(goals, jnp.float32), center, half)))
    return denormalize(robot, predict_many(params, states, alpha, method))


def save_adapted(directory, model: MetaModel, robot: Robot, states, summary: dict) -> None:
    n = int(jax.tree_util.tree_leaves(states)[0].shape[0])
    config = {"method": dataclasses.asdict(model.method), "n_states": n,
              "box": [model.box[0].tolist(), model.box[1].tolist()]}
    save_checkpoint(directory, {"meta": model.params, "states": states, "policy": model.policy}, kind="adapted",
                    config=config, files={"robot.json": json.dumps(robot.to_dict(), indent=1) + "\n",
                                          "summary.json": json.dumps(summary, indent=1) + "\n"})


@dataclasses.dataclass(frozen=True, eq=False)
class AdaptedPolicy:
    robot: Robot
    method: MethodConfig
    params: dict
    states: jax.Array
    policy: dict
    box: tuple[np.ndarray, np.ndarray]

    def commands(self, goals) -> np.ndarray:
        """Joint commands (G, 14, 7) of the kept (first) adapted solution for goals (G, 3)."""
        first = jax.tree_util.tree_map(lambda s: s[:1], self.states)
        return _commands(self.params, self.method, self.policy, self.box, first, self.robot, goals)[0]


def load_adapted(directory) -> AdaptedPolicy:
    directory = Path(directory)
    cfg = read_config(directory, kind="adapted")
    method = _method_config(cfg["method"])
    meta = init(jax.random.PRNGKey(0), method)
    one = jax.eval_shape(lambda: adapt_samples(meta, _five(np.zeros((5, 6)), np.zeros((5, 98))),
                                               jax.random.PRNGKey(0), method, cfg["n_states"])[0])
    template = {"meta": meta, "states": jnp.zeros(one.shape), "policy": init_policy(jax.random.PRNGKey(0))}
    p = jax.tree_util.tree_map(jnp.asarray, load_checkpoint(directory, template, kind="adapted"))
    robot = Robot.load(directory / "robot.json")
    return AdaptedPolicy(robot, method, p["meta"], p["states"], p["policy"],
                         (np.asarray(cfg["box"][0]), np.asarray(cfg["box"][1])))
