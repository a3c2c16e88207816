"""The reference robot i* (Sec. IV-D): its trajectories to a dataset's targets, the VAE and the policy on it."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from armfleet.checkpoint import load_checkpoint, read_config, save_checkpoint
from armfleet.data.generate import GenerateConfig, plan_robots
from armfleet.errors import ConfigError, FileFormatError
from armfleet.data.targets import TargetConfig, sample_targets
from armfleet.models.normalize import normalize
from armfleet.models.vae import VAEConfig, init_vae
from armfleet.policy.subpolicy import init_policy
from armfleet.robots.platforms import load
from armfleet.robots.robot import Robot
from armfleet.validate import config_from_dict


@dataclasses.dataclass(frozen=True)
class Reference:
    """The reference robot and its valid trajectories: tau (M, 98) normalised, end positions (M, 3)."""

    robot: Robot
    tau: np.ndarray
    end_positions: np.ndarray
    targets: np.ndarray


#: extra reference targets drawn in the workspace besides the dataset's own
REFERENCE_TARGETS = 1000


def reference_data(targets, *, platform: str = "yumi", seed: int = 0, box=None,
                   extra: int = REFERENCE_TARGETS) -> Reference:
    """Trajectories of the nominal robot of ``platform`` to ``targets`` (N, 3) and to ``extra`` more goals drawn
    uniformly in ``box`` (centre, half extents; default the dataset's), valid ones only.

    The reference robot is simulated, so its dataset can be dense at no cost: consistent latents (Sec. IV-D)
    match a demonstration to the reference trajectory with the nearest end state, so the spacing of the
    reference end states bounds how well a demonstration recorded at an arbitrary goal is labelled (measured:
    100 reference targets in the default box left a demonstration 3.6 cm from its nearest match). The dataset's
    own targets come first, so fleet trajectories match exactly.
    """
    targets = np.asarray(targets, dtype=np.float64)
    if isinstance(extra, bool) or not isinstance(extra, int) or extra < 0:
        raise ConfigError(f"--reference-targets {extra} must be a whole number >= 0 (extra reference goals)")
    if extra > 0:
        if box is None:
            cfg = TargetConfig()
            box = (np.asarray(cfg.center), np.asarray(cfg.half_extents))
        more = sample_targets(TargetConfig(count=extra, center=tuple(map(float, box[0])),
                                           half_extents=tuple(map(float, box[1]))),
                              key=jax.random.fold_in(jax.random.PRNGKey(seed), 99))
        targets = np.concatenate([targets, more])
    robot = load(platform)
    arrays = plan_robots([robot], targets, GenerateConfig(platforms=(platform,), seed=seed))
    valid = arrays["valid"][0]
    return Reference(robot, normalize(robot, arrays["trajectories"][0][valid]), arrays["end_positions"][0][valid],
                     np.asarray(targets)[valid])


def save_vae(directory, vae: dict, ref: Reference, cfg: VAEConfig, *, files=None, overwrite: bool = False):
    params = {"vae": vae, "reference": {"tau": jnp.asarray(ref.tau), "end_positions": jnp.asarray(ref.end_positions),
                                        "targets": jnp.asarray(ref.targets)}}
    config = {"vae": {"steps": cfg.steps, "learning_rate": cfg.learning_rate, "beta": cfg.beta,
                      "encoder": list(cfg.encoder)},
              "reference_robot": ref.robot.to_dict(), "n_reference": int(len(ref.tau))}
    return save_checkpoint(directory, params, kind="vae", config=config, files=files, overwrite=overwrite)


def load_vae(directory) -> tuple[dict, Reference]:
    config = read_config(directory, kind="vae")
    source = f"VAE {str(directory)!r}"
    vcfg = config_from_dict(VAEConfig, config.get("vae"), source=source)
    m = config.get("n_reference")
    if isinstance(m, bool) or not isinstance(m, int) or m < 1:
        raise FileFormatError(f"{source}: n_reference = {m!r} is not a count of trajectories: retrain it")
    if not isinstance(config.get("reference_robot"), dict):
        raise FileFormatError(f"{source} records no reference robot: retrain it")
    template = {"vae": init_vae(jax.random.PRNGKey(0), vcfg),
                "reference": {"tau": np.zeros((m, 98), np.float64), "end_positions": np.zeros((m, 3)),
                              "targets": np.zeros((m, 3))}}
    params = load_checkpoint(directory, template, kind="vae")
    ref = Reference(Robot.from_dict(config["reference_robot"], source=f"the reference robot of {source}"),
                    *(np.asarray(params["reference"][k], np.float64) for k in ("tau", "end_positions", "targets")))
    vae = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), params["vae"])
    return vae, ref


def train_reference_policy(vae: dict, ref: Reference, box, *, key: jax.Array, cfg, log=None) -> dict:
    """The sub-policy of armfleet: ``cfg.algo == "supervised"``: regression on the encoder means of the
    reference trajectories; ``"em"``: that regression refined by EM policy search on the reference robot."""
    from armfleet.models.vae import encode
    from armfleet.policy.train import train_em, train_supervised

    k_sup, k_em = jax.random.split(key)
    alphas = encode(vae, jnp.asarray(ref.tau, jnp.float32))[0]
    policy = train_supervised(ref.targets, alphas, box, key=k_sup, cfg=cfg,
                              log=log if cfg.algo == "supervised" else None)
    if cfg.algo == "em":
        policy = train_em(vae["decoder"], ref.robot, box, key=k_em, cfg=cfg, log=log, start=policy)
    return policy


def save_policy(directory, policy: dict, *, config: dict, files=None, overwrite: bool = False):
    return save_checkpoint(directory, policy, kind="policy", config=config, files=files, overwrite=overwrite)


def load_policy(directory) -> tuple[dict, dict]:
    config = read_config(directory, kind="policy")
    policy = load_checkpoint(directory, init_policy(jax.random.PRNGKey(0)), kind="policy")
    return jax.tree_util.tree_map(jnp.asarray, policy), config
