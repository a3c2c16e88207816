"""``armfleet train-vae``, ``train-policy`` and ``meta-train``: read a dataset, write a checkpoint directory."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Annotated, Literal

import jax
import jax.numpy as jnp
import numpy as np
import tyro

from armfleet.checkpoint import output_kind
from armfleet.cli.common import command_line, err, out, progress_bar
from armfleet.data import TargetConfig, load_dataset, sample_targets, to_jsonable
from armfleet.errors import ConfigError
from armfleet.io import claim_directory, is_resumable, start_resumable
from armfleet.meta import METHODS, REGISTRY, MethodConfig, Resume, TrainConfig, meta_train, task_data
from armfleet.models import VAEConfig, train_vae
from armfleet.policy import PolicyConfig, policy_errors
from armfleet.policy.adapted import save_model
from armfleet.provenance import code_commit
from armfleet.policy.reference import (REFERENCE_TARGETS, load_policy, load_vae, reference_data, save_policy,
                                       save_vae, train_reference_policy)
from armfleet.robots import PLATFORMS


class MetricsLog:
    """Collects metrics lines (JSONL) and drives a progress bar."""

    def __init__(self, update, stage: str, total: int, key: str):
        self.lines, self.update, self.stage, self.total, self.key = [], update, stage, total, key

    def __call__(self, metrics: dict) -> None:
        self.lines.append(json.dumps(metrics))
        self.update(self.stage, metrics[self.key] + 1, self.total)

    def text(self) -> str:
        return "\n".join(self.lines) + "\n"


def _box(ds) -> tuple[np.ndarray, np.ndarray]:
    t = ds.manifest["config"]["targets"]
    return np.asarray(t["center"], np.float64), np.asarray(t["half_extents"], np.float64)


@dataclasses.dataclass(frozen=True)
class TrainVAE:
    """Train the trajectory VAE (Eq. 2) on the reference robot's trajectories to the dataset's targets."""

    data: Path
    """a dataset directory (`armfleet generate`): its targets and workspace box"""
    out: Path
    """the VAE directory to write (new, or an earlier VAE with --overwrite)"""
    reference: Literal["yumi", "gen3", "panda", "baxter"] = "yumi"
    """the reference platform (its nominal robot) whose trajectories the VAE learns"""
    reference_targets: int = REFERENCE_TARGETS
    """extra goals for the reference robot besides the dataset's (a dense reference, see policy/reference.py)"""
    steps: int = VAEConfig.steps
    """Adam steps"""
    seed: int = 0
    """seed of the reference goals and the training"""
    overwrite: bool = False
    """replace an earlier VAE at --out"""

    def run(self) -> None:
        cfg = VAEConfig(steps=self.steps)
        ds = load_dataset(self.data)
        ref = reference_data(ds.targets, platform=self.reference, seed=self.seed, box=_box(ds),
                             extra=self.reference_targets)
        with claim_directory(self.out, output_kind("vae"), overwrite=self.overwrite):
            with progress_bar() as update:
                log = MetricsLog(update, "VAE", cfg.steps, "step")
                vae = train_vae(ref.tau, key=jax.random.PRNGKey(self.seed), cfg=cfg, log=log)
            save_vae(self.out, vae, ref, cfg, files={"metrics.jsonl": log.text()}, overwrite=self.overwrite)
        out.print(f"VAE on {ref.robot.name} ({len(ref.tau)} trajectories) -> {self.out}")


@dataclasses.dataclass(frozen=True)
class TrainPolicy:
    """Train the sub-policy pi(alpha | goal) on the reference robot: supervised regression on the VAE latents,
    refined by EM policy search (--algo em, the default) or not (--algo supervised)."""

    data: Path
    """a dataset directory (`armfleet generate`): its workspace box"""
    vae: Path
    """the reference VAE (`armfleet train-vae`)"""
    out: Path
    """the sub-policy directory to write (new, or an earlier one with --overwrite)"""
    algo: Literal["em", "supervised"] = "em"
    """em: supervised start refined by EM policy search; supervised: regression on the VAE latents only"""
    iterations: int = PolicyConfig.iterations
    """EM iterations"""
    seed: int = 0
    """seed of the training and the held-out goals"""
    overwrite: bool = False
    """replace an earlier sub-policy at --out"""

    def run(self) -> None:
        cfg = PolicyConfig(algo=self.algo, iterations=self.iterations)
        ds = load_dataset(self.data)
        vae, ref = load_vae(self.vae)
        box = _box(ds)
        key = jax.random.PRNGKey(self.seed)
        with claim_directory(self.out, output_kind("policy"), overwrite=self.overwrite):
            with progress_bar() as update:
                if self.algo == "em":
                    log = MetricsLog(update, "EM", cfg.iterations, "iteration")
                else:
                    log = MetricsLog(update, "supervised", cfg.supervised_steps, "step")
                policy = train_reference_policy(vae, ref, box, key=key, cfg=cfg, log=log)
            held_out = sample_targets(TargetConfig(count=200, center=tuple(box[0]), half_extents=tuple(box[1])),
                                      key=jax.random.fold_in(key, 7))
            errors = policy_errors(policy, vae["decoder"], ref.robot, held_out, box)
            config = {"algo": self.algo, "policy": to_jsonable(cfg), "box": [box[0].tolist(), box[1].tolist()],
                      "reference": ref.robot.name, "held_out_error_cm": float(100 * errors.mean())}
            save_policy(self.out, policy, config=config, files={"metrics.jsonl": log.text()}, overwrite=self.overwrite)
        out.print(f"{self.algo} policy on {ref.robot.name}: mean reaching error {100 * errors.mean():.3f} cm "
                  f"over {len(errors)} held-out goals -> {self.out}")


def select_robots(ds, spec: str) -> np.ndarray:
    """Robot indices from "all", platform names or robot names, comma-separated."""
    names = [r.name for r in ds.robots]
    picked = []
    for item in (s.strip() for s in spec.split(",") if s.strip()):
        if item == "all":
            picked += range(len(names))
        elif item in PLATFORMS:
            picked += [i for i, r in enumerate(ds.robots) if r.platform == item]
        elif item in names:
            picked.append(names.index(item))
        else:
            raise ConfigError(f"--train-robots: {item!r} is neither 'all', a platform nor a robot of the dataset")
    if not picked:
        raise ConfigError("--train-robots selects no robot")
    return np.unique(picked)


@dataclasses.dataclass(frozen=True)
class MetaTrain:
    """Meta-train a method (ours, MAML, VERSA, AVI) on the dataset's robots. An interrupted run (Ctrl-C, a kill)
    resumes from its last saved state when run again with the same options."""

    method: Literal["ours", "maml", "versa", "avi", "blr"]
    """the meta-learner: the paper's ours, MAML, VERSA, AVI, or blr (ours followed by a closed-form Bayesian
    last-layer step whose prior and noise are fitted on the training robots, armfleet.meta.methods.blr_posterior)"""
    data: Path
    """a dataset directory (`armfleet generate`)"""
    vae: Path
    """the reference VAE (`armfleet train-vae`): labels every trajectory with its consistent latent"""
    out: Path
    """the model directory to write (new, an interrupted run to resume, or an earlier model with --overwrite)"""
    policy: Annotated[Path | None, tyro.conf.arg(metavar="DIR")] = None
    """sub-policy directory (train-policy), copied into the model with the VAE so `armfleet adapt` can use it"""
    train_robots: str = "all"
    """comma-separated: all, platform names (yumi, gen3, panda, baxter) or robot names of the dataset"""
    epochs: int = TrainConfig.epochs
    """passes over the training robots (each floor(robots / meta-batch) steps)"""
    meta_batch: int = TrainConfig.meta_batch
    """robots (tasks) per step"""
    learning_rate: float = TrainConfig.learning_rate
    """Adam's step size; the paper's 1e-4 (the paper preset of `reproduce` uses 1e-3)"""
    end_weight: float = TrainConfig.end_weight
    """weight of the task-space term of the outer loss (the end position of each query trajectory through the
    training robot's forward kinematics; 0: the paper's loss alone); adaptation never needs the kinematics"""
    seed: int = 0
    """seed of the initialisation and the task sampling"""
    save_every: int = 25
    """epochs between saved training states (what a rerun resumes from)"""
    overwrite: bool = False
    """replace an earlier model (or an interrupted run of other options) at --out"""

    def run(self) -> None:
        assert self.method in METHODS
        method = MethodConfig(method=self.method)
        cfg = TrainConfig(epochs=self.epochs, meta_batch=self.meta_batch, learning_rate=self.learning_rate,
                          end_weight=self.end_weight)
        if self.save_every < 1:
            raise ConfigError(f"--save-every {self.save_every} must be at least 1")
        ds = load_dataset(self.data)
        vae, ref = load_vae(self.vae)
        if self.policy is not None:
            load_policy(self.policy)  # fail now, not after the training or at `adapt`, if it is not a policy
        ids = select_robots(ds, self.train_robots)
        fingerprint = {"method": to_jsonable(method), "train": to_jsonable(cfg), "seed": self.seed,
                       "train_robots": [ds.robots[i].name for i in ids], "data": ds.manifest.get("config")}
        kind = output_kind("meta")
        # an interrupted run of this command is resumed; anything else follows the --out rules (armfleet.io)
        resuming = is_resumable(self.out, kind) and not self.overwrite
        with claim_directory(self.out, kind, overwrite=self.overwrite or resuming):
            if not resuming:
                start_resumable(self.out, kind, overwrite=self.overwrite)
            resume = Resume(self.out / "resume", fingerprint=fingerprint, every=self.save_every)
            data, dist = task_data(ds, vae, ref)
            start = time.perf_counter()
            with progress_bar() as update:
                log = MetricsLog(update, f"meta-train {self.method}", cfg.epochs, "epoch")
                params = meta_train(method, cfg, data, ids, key=jax.random.PRNGKey(self.seed), log=log, resume=resume)
            seconds = time.perf_counter() - start
            latents = None
            if REGISTRY[self.method].task_latent:  # the training robots' task latents, for out-of-distribution warnings
                from armfleet.meta import Support, encode_task

                latents = []
                for i in ids:
                    s = np.flatnonzero(ds.valid[i])[:5]
                    support = Support(jnp.asarray(data.alpha[i, s], jnp.float32),
                                      jnp.asarray(data.tau[i, s], jnp.float32))
                    latents.append(np.asarray(encode_task(params, support)[0]).tolist())
            about = {"about": {"command": command_line(), "commit": code_commit(),
                               "train": to_jsonable(cfg), "seed": self.seed, "seconds": seconds,
                               "train_robots": [ds.robots[i].name for i in ids],
                               "match_distance_m": {"mean": float(dist[ds.valid].mean()),
                                                    "max": float(dist[ds.valid].max())}}}
            # overwrite: replaces this run's own in-progress directory
            save_model(self.out, params, method, vae_dir=self.vae, policy_dir=self.policy,
                       targets=ds.manifest["config"]["targets"], train_latents=latents, about=about,
                       overwrite=True, files={"metrics.jsonl": log.text()})
        if resume.resumed_from:
            err.print(f"resumed from epoch {resume.resumed_from}")
        err.print(f"trained in {seconds:.1f} s")
        out.print(f"{self.method} on {len(ids)} robots, final loss {json.loads(log.lines[-1])['loss']:.4f} "
                  f"-> {self.out}")
