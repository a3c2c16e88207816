"""``armfleet train-vae``, ``train-policy`` and ``meta-train``: read a dataset, write a checkpoint directory."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from armfleet.checkpoint import save_checkpoint
from armfleet.cli.common import err, out, progress_bar
from armfleet.data import TargetConfig, load_dataset, sample_targets, to_jsonable
from armfleet.errors import ConfigError
from armfleet.meta import METHODS, MethodConfig, TrainConfig, meta_train, task_data
from armfleet.models import VAEConfig, train_vae
from armfleet.policy import PolicyConfig, reaching_errors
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
    out: Path
    reference: Literal["yumi", "gen3", "panda", "baxter"] = "yumi"
    reference_targets: int = REFERENCE_TARGETS
    """extra goals for the reference robot besides the dataset's (a dense reference, see policy/reference.py)"""
    steps: int = VAEConfig.steps
    seed: int = 0

    def run(self) -> None:
        ds = load_dataset(self.data)
        ref = reference_data(ds.targets, platform=self.reference, seed=self.seed, box=_box(ds),
                             extra=self.reference_targets)
        cfg = VAEConfig(steps=self.steps)
        with progress_bar() as update:
            log = MetricsLog(update, "VAE", cfg.steps, "step")
            vae = train_vae(ref.tau, key=jax.random.PRNGKey(self.seed), cfg=cfg, log=log)
        save_vae(self.out, vae, ref, cfg, files={"metrics.jsonl": log.text()})
        out.print(f"VAE on {ref.robot.name} ({len(ref.tau)} trajectories) -> {self.out}")


@dataclasses.dataclass(frozen=True)
class TrainPolicy:
    """Train the sub-policy pi(alpha | goal) on the reference robot: supervised regression on the VAE latents,
    refined by EM policy search (--algo em, the default) or not (--algo supervised)."""

    data: Path
    vae: Path
    out: Path
    algo: Literal["em", "supervised"] = "em"
    iterations: int = PolicyConfig.iterations
    seed: int = 0

    def run(self) -> None:
        ds = load_dataset(self.data)
        vae, ref = load_vae(self.vae)
        box = _box(ds)
        cfg = PolicyConfig(algo=self.algo, iterations=self.iterations)
        key = jax.random.PRNGKey(self.seed)
        with progress_bar() as update:
            if self.algo == "em":
                log = MetricsLog(update, "EM", cfg.iterations, "iteration")
            else:
                log = MetricsLog(update, "supervised", cfg.supervised_steps, "step")
            policy = train_reference_policy(vae, ref, box, key=key, cfg=cfg, log=log)
        held_out = sample_targets(TargetConfig(count=200, center=tuple(box[0]), half_extents=tuple(box[1])),
                                  key=jax.random.fold_in(key, 7))
        errors = reaching_errors(policy, vae["decoder"], ref.robot, held_out, box)
        config = {"algo": self.algo, "policy": to_jsonable(cfg), "box": [box[0].tolist(), box[1].tolist()],
                  "reference": ref.robot.name, "held_out_error_cm": float(100 * errors.mean())}
        save_policy(self.out, policy, config=config, files={"metrics.jsonl": log.text()})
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
    """Meta-train a method (ours, MAML, VERSA, AVI) on the dataset's robots."""

    method: Literal["ours", "maml", "versa", "avi"]
    data: Path
    vae: Path
    out: Path
    policy: Path | None = None
    """sub-policy directory (train-policy) recorded in the model, so `armfleet adapt` can use it"""
    train_robots: str = "all"
    epochs: int = TrainConfig.epochs
    meta_batch: int = TrainConfig.meta_batch
    learning_rate: float = TrainConfig.learning_rate
    seed: int = 0

    def run(self) -> None:
        assert self.method in METHODS
        ds = load_dataset(self.data)
        vae, ref = load_vae(self.vae)
        data, dist = task_data(ds, vae, ref)
        ids = select_robots(ds, self.train_robots)
        method = MethodConfig(method=self.method)
        cfg = TrainConfig(epochs=self.epochs, meta_batch=self.meta_batch, learning_rate=self.learning_rate)
        start = time.perf_counter()
        with progress_bar() as update:
            log = MetricsLog(update, f"meta-train {self.method}", cfg.epochs, "epoch")
            params = meta_train(method, cfg, data, ids, key=jax.random.PRNGKey(self.seed), log=log)
        seconds = time.perf_counter() - start
        latents = None
        if self.method != "maml":  # the task latents of the training robots, for out-of-distribution warnings
            from armfleet.meta import Support, encode_task

            latents = []
            for i in ids:
                s = np.flatnonzero(ds.valid[i])[:5]
                support = Support(jnp.asarray(data.alpha[i, s], jnp.float32), jnp.asarray(data.tau[i, s], jnp.float32))
                latents.append(np.asarray(encode_task(params, support)[0]).tolist())
        if self.policy is not None:
            load_policy(self.policy)  # fail now, not at `adapt`, if it is not a policy
        config = {"method": to_jsonable(method), "train": to_jsonable(cfg), "seed": self.seed,
                  "vae_dir": str(Path(self.vae).resolve()),
                  "policy_dir": str(Path(self.policy).resolve()) if self.policy else None,
                  "targets": ds.manifest["config"]["targets"], "train_latents": latents,
                  "train_robots": [ds.robots[i].name for i in ids], "seconds": seconds,
                  "match_distance_m": {"mean": float(dist[ds.valid].mean()), "max": float(dist[ds.valid].max())}}
        save_checkpoint(self.out, params, kind="meta", config=config, files={"metrics.jsonl": log.text()})
        err.print(f"trained in {seconds:.1f} s")
        out.print(f"{self.method} on {len(ids)} robots, final loss {json.loads(log.lines[-1])['loss']:.4f} "
                  f"-> {self.out}")
