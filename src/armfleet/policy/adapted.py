"""A trained meta-model adapted to one robot from a few demonstrations, and acting with it.

A *meta-model directory* (:func:`save_model`) holds the meta-parameters with copies of the VAE and sub-policy
they need: ``armfleet meta-train`` writes one, ``armfleet reproduce`` one per method of scenario (b) under
``models/b-METHOD/``, and armfleet ships some (``armfleet models``). It works wherever it is copied.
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

from armfleet.checkpoint import load_checkpoint, output_kind, read_config, save_checkpoint
from armfleet.data.targets import TargetConfig, sample_targets
from armfleet.errors import FileFormatError
from armfleet.meta.latents import consistent_latents
from armfleet.meta.methods import (REGISTRY, MethodConfig, Nominal, Support, adapt_policies, adapt_samples,
                                   encode_task, init, predict_many)
from armfleet.models.normalize import denormalize, normalize
from armfleet.policy.reference import Reference, load_policy, load_vae
from armfleet.policy.subpolicy import goal_latents, init_policy
from armfleet.rollout import executed_commands, executed_ends
from armfleet.robots.robot import Robot
from armfleet.validate import config_from_dict

SAMPLES = 20
#: the output kind of an adapted policy directory (armfleet.io)
ADAPTED_KIND = output_kind("adapted")
MATCH_WARNING_M = 0.02
#: a mean miss of the demonstrations' own end positions above this (m) is warned about
FIT_WARNING_M = 0.02


@dataclasses.dataclass(frozen=True, eq=False)
class MetaModel:
    method: MethodConfig
    params: dict
    vae: dict
    ref: Reference
    policy: dict
    box: tuple[np.ndarray, np.ndarray]
    train_latents: np.ndarray | None
    #: how its training trajectories were labelled (armfleet.eval.reproduce.LABELS): adaptation labels the
    #: demonstrations the same way
    labels: str = "encoder"


def _method_config(cfg: dict, source: str) -> MethodConfig:
    return config_from_dict(MethodConfig, cfg.get("method"), source=f"the method of {source}")


def _box(value, source: str) -> tuple[np.ndarray, np.ndarray]:
    """A stored workspace box [[cx, cy, cz], [hx, hy, hz]] (m)."""
    try:
        box = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        box = None
    if box is None or box.shape != (2, 3) or not np.all(np.isfinite(box)) or np.any(box[1] < 0):
        raise FileFormatError(f"{source}: the workspace box {value!r} is not [[3 numbers], [3 numbers >= 0]]: "
                              "regenerate it")
    return box[0], box[1]


def save_model(directory, params, method: MethodConfig, *, vae_dir, policy_dir, targets: dict, train_latents,
               about: dict, overwrite: bool = False, files: dict | None = None, labels: str = "encoder") -> Path:
    """Write a self-contained meta-model directory: the meta-parameters (a ``meta`` checkpoint) with copies of
    its VAE (``vae/``) and sub-policy (``policy/``; ``policy_dir`` None: a model without one, which ``adapt``
    refuses), so the directory works wherever it is copied. ``targets``:
    the workspace box (``center``, ``half_extents``); ``train_latents``: the task latents of the training robots
    (None for MAML); ``about``: ``{"about": {...}}``, what made it (command, commit, training), kept in its
    config; ``labels``: how its training trajectories got their latents ("encoder" or "policy")."""
    copies = {"vae": vae_dir} if policy_dir is None else {"vae": vae_dir, "policy": policy_dir}
    config = {"method": dataclasses.asdict(method), "vae_dir": "vae",
              "policy_dir": None if policy_dir is None else "policy", "targets": targets,
              "train_latents": train_latents, "labels": labels, **about}
    return save_checkpoint(directory, params, kind="meta", config=config, overwrite=overwrite, files=files,
                           copies=copies)


def resolve_model(name: str | Path) -> Path:
    """A model directory: ``name`` itself; an ``armfleet reproduce`` run (its scenario (b) model of ours); or the
    name of a model that ships with armfleet (``armfleet models``)."""
    from armfleet.pretrained import pretrained_path

    path = Path(name)
    if (path / "models" / "b-ours" / "config.json").exists():  # an `armfleet reproduce` run
        return path / "models" / "b-ours"
    if (path / "units").is_dir():
        raise FileFormatError(f"{str(path)!r} has no scenario (b) model of ours yet: let the run finish")
    if not path.exists() and (shipped := pretrained_path(str(name))) is not None:
        return shipped
    return path


def load_model(directory: str | Path) -> MetaModel:
    """A meta-model (:func:`save_model`'s layout) from a directory, a reproduce run or a shipped model's name."""
    directory = resolve_model(directory)
    cfg = read_config(directory, kind="meta")
    method = _method_config(cfg, repr(str(directory)))
    params = jax.tree_util.tree_map(jnp.asarray, load_checkpoint(directory, init(jax.random.PRNGKey(0), method),
                                                                 kind="meta"))
    if not isinstance(cfg.get("policy_dir"), str) or not cfg["policy_dir"]:
        raise FileFormatError(f"meta-model {str(directory)!r} records no sub-policy: rerun `armfleet meta-train` "
                              "with --policy DIR")
    if not isinstance(cfg.get("vae_dir"), str):
        raise FileFormatError(f"meta-model {str(directory)!r} records no VAE directory: rerun `armfleet meta-train`")
    # relative paths (the self-contained layout) are relative to the model directory
    vae_dir, pol_dir = directory / cfg["vae_dir"], directory / cfg["policy_dir"]
    train_z = cfg.get("train_latents") or None
    targets = cfg.get("targets", {})
    source = f"meta-model {str(directory)!r}"
    if train_z is not None:
        train_z = np.asarray(train_z, dtype=np.float64) if _is_matrix(train_z) else None
    if not isinstance(targets, dict):
        raise FileFormatError(f"{source} has no workspace box: regenerate it")
    box = _box([targets.get("center"), targets.get("half_extents")], source)
    labels = cfg.get("labels", "encoder")
    if labels not in ("encoder", "policy"):
        raise FileFormatError(f"{source} records latent labels {labels!r}, not encoder or policy: regenerate it")
    vae, ref = load_vae(vae_dir)
    policy, _ = load_policy(pol_dir)
    return MetaModel(method, params, vae, ref, policy, box, train_z, labels)


def _is_matrix(value) -> bool:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return False
    return a.ndim == 2 and a.shape[0] > 1 and bool(np.all(np.isfinite(a)))


def _five(alpha, tau, nominal: Nominal | None = None) -> Support:
    """The meta-learners' encoder takes exactly 5 demonstrations: the first 5, or all repeated cyclically."""
    idx = np.arange(5) % len(alpha)
    return Support(jnp.asarray(alpha[idx], jnp.float32), jnp.asarray(tau[idx], jnp.float32), nominal)


#: named stream of the cross-validation's keys: leaving demonstration i out uses fold_in(key, CV_STREAM + i)
CV_STREAM = 100


def cross_validated_misses(model: MetaModel, robot: Robot, alpha, tau, ends, *, key: jax.Array,
                           n: int = SAMPLES) -> list[float] | None:
    """Leave-one-out cross-validation of the adaptation: for each of the K demonstrations, the policy adapted to
    the other K - 1 alone (as :func:`_five` gives them to the encoder: repeated cyclically to 5, or the first 5;
    kept as ``adapt_robot`` keeps its best) drives ``robot`` to that demonstration's goal, and its miss is the
    distance (m) of the executed end position (float64 FK) from the measured one, ``ends`` (K, 3). alpha (K, 6)
    and tau (K, 98) are the demonstrations' latents and normalised trajectories. None for fewer than 2
    demonstrations.

    An estimate of the reach error at goals the demonstrations did not show, from the demonstrations alone and
    with one demonstration fewer than the policy has (so, if anything, pessimistic). For blr the adaptation to
    the K - 1 chooses its own prior strength among them (blr_task_ratio), so the left-out one plays no part in
    it. Measured on the paper run's models (benchmarks/blr_region.py, blr's own form of it through the
    description): 0.81 / 0.92 cm where blr's true error is 0.85 / 0.94 cm in scenarios (a) / (b)."""
    k = len(alpha)
    if k < 2:
        return None
    nominal = Nominal.of(robot)
    misses = []
    for i in range(k):
        rest = np.delete(np.arange(k), i)
        states, losses, _ = adapt_policies(model.params, _five(alpha[rest], tau[rest], nominal),
                                           jax.random.fold_in(key, CV_STREAM + i), model.method, n)
        best = int(np.argmin(np.asarray(losses)))
        pred = predict_many(model.params, jax.tree_util.tree_map(lambda s: s[best:best + 1], states),
                            alpha[i:i + 1], model.method)  # (1, 1, 98)
        misses.append(float(np.linalg.norm(executed_ends(robot, pred)[0, 0] - ends[i])))
    return misses


def adapt_robot(model: MetaModel, robot: Robot, joints, ends, *, key: jax.Array, keep: str = "best"):
    """Adapt to ``robot`` from demonstrations joints (K, 14, 7) / ends (K, 3) (measured end positions, the
    truth). Returns (states, summary, robot): the robot that predicts as the demonstrations show, the description
    with its tool point calibrated where the measured ends disagree with its FK (armfleet.robots.calibrate)."""
    alpha, match = consistent_latents(ends, model.ref.end_positions, model.ref.tau, model.vae)
    if model.labels == "policy":  # the model was trained on alpha' = pi(end position)
        alpha = goal_latents(model.policy, ends, model.box)
    if match.max() > MATCH_WARNING_M:
        warnings.warn(f"demonstration {int(np.argmax(match))} ends {match.max() * 100:.1f} cm from every reference "
                      "trajectory: it lies outside the workspace the model was trained on", stacklevel=2)
    if len(alpha) != 5:
        warnings.warn(f"{len(alpha)} demonstrations: the task encoder takes 5, so "
                      + ("the first 5 are used" if len(alpha) > 5 else "they are repeated to 5"), stacklevel=2)
    tau = normalize(robot, joints)
    robot, description = _calibrated(robot, joints[:, -1], ends)
    support = _five(alpha, tau, Nominal.of(robot))  # blr chooses its prior strength through the robot model
    n = 1 if REGISTRY[model.method.method].single_solution else SAMPLES
    states, losses, draws = adapt_policies(model.params, support, key, model.method, n)
    losses = np.asarray(losses)
    best = int(np.argmin(losses))
    # per-demonstration fit of the kept solution
    fit = predict_many(model.params, jax.tree_util.tree_map(lambda s: s[best:best + 1], states), alpha, model.method)[0]
    fit_q = executed_commands(robot, fit)  # the fit, on the robot that predicts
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
    cv = cross_validated_misses(model, robot, alpha, tau, ends, key=key, n=n)
    if cv is not None:
        summary["cv_end_error_m"] = float(np.mean(cv))
        for d, miss in zip(summary["per_demo"], cv):
            d["cv_end_error_m"] = miss
    # the model's own uncertainty: spread of predicted end positions across the samples on probe goals
    probes = sample_targets(TargetConfig(count=20, center=tuple(model.box[0]), half_extents=tuple(model.box[1])),
                            key=jax.random.fold_in(key, 1))
    probe = predict_many(model.params, draws, goal_latents(model.policy, probes, model.box), model.method)
    spread = executed_ends(robot, probe).std(axis=0)  # (20, 3) over samples
    summary["end_spread_m"] = float(np.linalg.norm(spread, axis=-1).mean())
    warnings_ = []
    fit_cm = 100 * float(np.mean([d["end_error_m"] for d in summary["per_demo"]]))
    summary["demo_end_error_m"] = fit_cm / 100
    if fit_cm / 100 > FIT_WARNING_M:
        warnings_.append(
            f"the adapted policy misses its own demonstrations' end positions by {fit_cm:.1f} cm on average: expect "
            "reaching errors of that size or more (the demonstrations may lie outside the model's workspace, or the "
            "robot is unlike the model's training robots); the sample spread "
            f"({100 * summary['end_spread_m']:.2f} cm) is the model's own uncertainty and does not measure this")
    if cv is not None and summary["cv_end_error_m"] > FIT_WARNING_M:
        warnings_.append(
            f"each demonstration's end, predicted by the policy adapted to the other {len(alpha) - 1} alone, is missed "
            f"by {100 * summary['cv_end_error_m']:.1f} cm on average: expect reaching errors of about that size at "
            "goals the demonstrations did not show (more demonstrations, spread over the workspace, help; act's end "
            "refinement, its default, corrects each trajectory's end on the robot model)")
    if model.train_latents is not None and REGISTRY[model.method.method].task_latent:
        z = np.asarray(encode_task(model.params, support)[0])
        train = model.train_latents
        d = np.linalg.norm(train[:, None] - train[None], axis=-1)
        np.fill_diagonal(d, np.inf)
        typical = float(np.median(d.min(axis=1)))
        nearest = float(np.linalg.norm(train - z, axis=-1).min())
        summary["latent"] = {"z": z.tolist(), "nearest_training_distance": nearest,
                             "typical_training_spacing": typical}
        if nearest > 5 * typical:
            warnings_.append(f"this robot looks out of the training distribution: its task latent is {nearest:.3g} "
                             f"from the nearest training robot (training robots are {typical:.3g} apart): expect "
                             "larger errors")
    if description is not None:
        summary["description"] = description
        warnings_.insert(0, description["message"])
    summary["warnings"] = warnings_
    if keep == "best":
        states = jax.tree_util.tree_map(lambda s: s[best:best + 1], states)
    return states, summary, robot


#: measured end positions within this (m) of the description's FK: the description is taken as right
DESCRIPTION_TOLERANCE = 3e-3  # the demonstrations' own measurement noise


def _calibrated(robot: Robot, q_end, ends) -> tuple[Robot, dict | None]:
    """The robot to predict with, and (where the demonstrations disagree with the description) what was found."""
    from armfleet.robots.calibrate import calibrate_tool

    cal = calibrate_tool(robot, q_end, ends)
    if cal.before.max() <= DESCRIPTION_TOLERANCE:
        return robot, None
    used = cal.after.mean() < 0.5 * cal.before.mean()  # the offset explains most of the discrepancy
    info = {"discrepancy_m": cal.before.tolist(), "tool_offset_m": cal.offset.tolist(),
            "residual_m": cal.after.tolist(), "predict_with": "calibrated tool point" if used else "description"}
    info["message"] = (
        f"the demonstrations' measured end positions differ from the robot description's FK by "
        f"{1000 * cal.before.mean():.1f} mm on average (at most {1000 * cal.before.max():.1f} mm): the policy is "
        "adapted to the measurements. " + (
            f"A tool point moved by {np.round(cal.offset, 4).tolist()} m (tool frame) explains them to "
            f"{1000 * cal.after.mean():.1f} mm on average (at most {1000 * cal.after.max():.1f} mm; the rest: a link "
            "of another length?); act predicts with it." if used else
            f"No tool offset explains them (the best leaves {1000 * cal.after.mean():.1f} mm on average): act's "
            "predicted errors use the description and can be off by about that much."))
    return (cal.robot if used else robot), info


def _commands(params, method: MethodConfig, policy: dict, box, states, robot, goals) -> np.ndarray:
    """Joint commands (S, G, 14, 7) of S adapted states for goals (G, 3): goal -> sub-policy mean -> decoder."""
    return denormalize(robot, predict_many(params, states, goal_latents(policy, goals, box), method))


def save_adapted(directory, model: MetaModel, robot: Robot, states, summary: dict, *,
                 overwrite: bool = False) -> None:
    n = int(jax.tree_util.tree_leaves(states)[0].shape[0])
    config = {"method": dataclasses.asdict(model.method), "n_states": n,
              "box": [model.box[0].tolist(), model.box[1].tolist()]}
    save_checkpoint(directory, {"meta": model.params, "states": states, "policy": model.policy}, kind="adapted",
                    config=config, files={"robot.json": json.dumps(robot.to_dict(), indent=1) + "\n",
                                          "summary.json": json.dumps(summary, indent=1) + "\n"},
                    overwrite=overwrite)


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
    method = _method_config(cfg, repr(str(directory)))
    n_states = cfg.get("n_states")
    if not isinstance(n_states, int) or isinstance(n_states, bool) or not 1 <= n_states <= 1000:
        raise FileFormatError(f"adapted policy {str(directory)!r}: n_states = {n_states!r} is not a count of kept "
                              "solutions: adapt again")
    box = _box(cfg.get("box"), f"adapted policy {str(directory)!r}")
    meta = init(jax.random.PRNGKey(0), method)
    one = jax.eval_shape(lambda: adapt_samples(meta, _five(np.zeros((5, 6)), np.zeros((5, 98))),
                                               jax.random.PRNGKey(0), method, n_states)[0])
    template = {"meta": meta, "states": jnp.zeros(one.shape), "policy": init_policy(jax.random.PRNGKey(0))}
    p = jax.tree_util.tree_map(jnp.asarray, load_checkpoint(directory, template, kind="adapted"))
    robot = Robot.load(directory / "robot.json")
    return AdaptedPolicy(robot, method, p["meta"], p["states"], p["policy"], box)
