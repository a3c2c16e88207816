"""The visuomotor picking experiment of Sec. V-D, end to end and resumable (``armfleet reproduce --experiment
picking``).

Stages, each written to the run directory once and loaded when a run resumes (same config):

1. ``data/``: the scenes (training, evaluation, demonstration; each from its own key stream), their camera
   images, the reference YuMi's motions to every training scene's grasp point and the fleet's motions to the
   first ``fleet_targets`` of them (:func:`armfleet.picking.ik.grasp_motion`).
2. ``models/vae``: the trajectory VAE on the reference motions (Eq. 2); its decoder is the no-adaptation policy.
3. ``models/cnn``: the CNN sub-policy regressed on the encoder means of the reference motions, then refined by EM
   on the reference robot with the simulated grasp outcome (:mod:`armfleet.picking.em`).
4. ``models/<method>``: meta-training of every method on the fleet (all training seeds vmapped in one program).
   The fleet's motions are labelled with the CNN's latent of their scene's image: what a decoder gets at run time
   (the issue-13 finding for reaching: labels that differ from the run-time latents cost accuracy).
5. ``eval/<gripper>.json``: per test gripper, 5 demonstrations (the true robot's motions in demonstration scenes,
   their latents from the CNN), 20 sampled policies per method and seed, the one with the lowest support loss
   kept (Sec. IV-B), one pick per evaluation scene in MuJoCo. Rows: every method, no adaptation (the reference
   decoder), and the scripted grasp (the true robot's own motion to the true grasp point: the simulator's ceiling).
6. ``results.json``, ``report.md``, ``success.png``, ``frames.png``, ``pick.gif`` (+ still), ``pick.json``
   (``armfleet simulate --pick`` replays it).
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from armfleet.checkpoint import load_checkpoint, save_checkpoint
from armfleet.errors import ConfigError
from armfleet.eval.metrics import mean_ci95
from armfleet.io import atomic_write_bytes, atomic_write_text, is_resumable, marked_kind, start_resumable
from armfleet.meta.baselines import best_sample
from armfleet.meta.methods import METHODS, MethodConfig, Support, adapt_samples, end_keypoints, init, predict_many
from armfleet.meta.train import TaskData, TrainConfig, meta_train_runs, run_params
from armfleet.models.decoder import decode
from armfleet.models.normalize import normalize, scales
from armfleet.models.vae import VAEConfig, encode, init_vae, train_vae
from armfleet.picking.cnn import CNNConfig, init_cnn, predict_latents, train_supervised
from armfleet.picking.em import PickEMConfig, train_em
from armfleet.picking.ik import grasp_motion, lift_motion
from armfleet.picking.robot import TEST_GRIPPERS, picking_fleet, picking_robot
from armfleet.picking.scene import Scene, render_scenes, sample_scenes
from armfleet.picking.sim import MAX_TCP_SPEED, PickSim
from armfleet.robots.ik import stack_params
from armfleet.rollout import executed_commands

RUN_KIND = "picking-run"
SHOTS = 5
#: key stream ids (fold_in of the run key)
STREAM = {"train_scenes": 1, "eval_scenes": 2, "demo_scenes": 3, "vae": 4, "cnn": 5, "em": 6, "meta": 7,
          "adapt": 8}


@dataclasses.dataclass(frozen=True)
class PickingConfig:
    """One picking run. fleet: training YuMi variants (link factors and gripper change); train_scenes: images of
    the CNN and reference motions of the VAE; fleet_targets: motions per fleet robot; eval_scenes: picks per test
    gripper, method and seed; samples: sampled policies per adaptation (j); end_keypoints: the chain points the
    task-space term of the outer loss matches at the last command (1: the tool point, as in reaching; 2: the last
    joint's origin too, which fixes the tool axis; see :func:`task_data`); end_steps: the last commands whose
    keypoints the term matches (1: the grasp pose; 5: the pre-grasp pose and the descent too, a path term);
    standardize_latents: the methods whose meta-learners see every latent standardised by the fleet latents' mean
    and spread (:func:`meta_latents`; ours, not MAML: measured there); train: the meta-training, with the first
    releases' initialisation (``centred_init`` False: the committed picking results' own; the centred one was
    measured in reaching only)."""

    fleet: int = 100
    train_scenes: int = 2000
    fleet_targets: int = 200
    eval_scenes: int = 200
    demo_scenes: int = 50
    samples: int = 20
    methods: tuple[str, ...] = ("ours", "maml")
    seeds: int = 3
    #: meta-trainings per seed, the one with the lowest final training loss kept (:func:`select_restarts`)
    restarts: int = 3
    seed: int = 0
    vae: VAEConfig = VAEConfig(steps=3000)
    cnn: CNNConfig = CNNConfig(epochs=10)
    em: PickEMConfig = PickEMConfig()
    train: TrainConfig = TrainConfig(epochs=1000, learning_rate=1e-3, centred_init=False)
    grippers: tuple[float, ...] = TEST_GRIPPERS
    end_keypoints: int = 2
    end_steps: int = 1
    standardize_latents: tuple[str, ...] = ("ours",)

    def __post_init__(self):
        for m in self.methods:
            if m not in METHODS:
                raise ConfigError(f"unknown method {m!r}: choose from {', '.join(METHODS)}")
        for name in ("fleet", "train_scenes", "fleet_targets", "eval_scenes", "seeds", "restarts", "samples"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"picking {name} must be a whole number >= 1, got {v!r}")
        if self.fleet_targets > self.train_scenes:
            raise ConfigError(f"fleet_targets {self.fleet_targets} exceeds train_scenes {self.train_scenes}")
        if self.end_keypoints not in (1, 2):
            raise ConfigError(f"end_keypoints must be 1 (the tool point) or 2 (and the last joint), got "
                              f"{self.end_keypoints}")
        if isinstance(self.end_steps, bool) or not isinstance(self.end_steps, int) or not 1 <= self.end_steps <= 14:
            raise ConfigError(f"end_steps must be a whole number in 1..14, got {self.end_steps!r}")
        for m in self.standardize_latents:
            if m not in METHODS:
                raise ConfigError(f"standardize_latents: unknown method {m!r}: choose from {', '.join(METHODS)}")
        if self.demo_scenes < SHOTS:
            raise ConfigError(f"demo_scenes {self.demo_scenes} must be at least {SHOTS}")
        if self.train.meta_batch > self.fleet:
            raise ConfigError(f"meta_batch {self.train.meta_batch} exceeds the fleet of {self.fleet} robots")


PRESETS = {
    # the paper's sizes (Sec. V-D): 100 simulated YuMis, 4 test grippers, 5 demonstrations, 20 sampled policies;
    # 3000 epochs; 3 training seeds; 200 evaluation scenes per gripper (the paper: 20 real picks)
    # the task-space term on the tool pose (end_keypoints 2) with weight 3 and a cosine schedule: measured against the
    # tool point alone on the previous release's paper run (see task_data); over the last 5 commands (end_steps 5: the
    # descent too): 91.5-92.7% per gripper against 60-69% at paper size, same data and CNN; with one IK branch over
    # the area (picking.ik.area_seed) 91.8-93.0%, two of the three seeds 98.5-99.5%, the third stuck in all 3 restarts;
    # with ours' latents standardised (meta_latents) one restart per seed suffices (README, picking section)
    "paper": PickingConfig(restarts=1, train_scenes=3000, vae=VAEConfig(steps=4000), cnn=CNNConfig(epochs=16),
                           train=TrainConfig(epochs=3000, learning_rate=1e-3, end_weight=3.0, schedule="cosine",
                                             centred_init=False),
                           end_steps=5),
    # a smoke run of the whole pipeline in a few minutes on 2 cores (1 seed, 600 images, 150 epochs, 40 scenes per
    # gripper): its numbers say nothing about the method
    "quick": PickingConfig(restarts=1, end_steps=5, fleet=30, train_scenes=600, fleet_targets=100, eval_scenes=40,
                           seeds=1,
                           vae=VAEConfig(steps=1500), cnn=CNNConfig(epochs=6),
                           em=PickEMConfig(iterations=2, scenes=8, samples=4),
                           train=TrainConfig(epochs=150, meta_batch=8, learning_rate=1e-3, end_weight=3.0,
                                             schedule="cosine", centred_init=False)),
    # the tests' end-to-end run: every stage at toy size
    "tiny": PickingConfig(methods=("ours",), fleet=10, train_scenes=128, fleet_targets=40, eval_scenes=4,
                          demo_scenes=8, samples=4, seeds=1, restarts=1, vae=VAEConfig(steps=200),
                          cnn=CNNConfig(epochs=1),
                          em=PickEMConfig(iterations=1, scenes=2, samples=2, kl_bound=0.5),
                          train=TrainConfig(epochs=5, meta_batch=4, learning_rate=1e-3, centred_init=False)),
}


def config_dict(cfg: PickingConfig) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def config_from_dict(values: dict) -> PickingConfig:
    """:func:`config_dict` inverted: a run's ``config.json`` back as its config. A run written before a setting
    existed gets the value it ran with (``standardize_latents``: none; ``train.centred_init``: False); an unknown
    setting is refused."""

    def build(cls, values: dict):
        fields = {f.name: f for f in dataclasses.fields(cls)}
        if unknown := sorted(set(values) - set(fields)):
            raise ConfigError(f"unknown {cls.__name__} setting(s) {', '.join(unknown)}: the run was written by "
                              f"another armfleet version")
        kw = {}
        for name, v in values.items():
            default = fields[name].default
            if dataclasses.is_dataclass(default):
                v = build(type(default), v)
            elif isinstance(default, tuple):
                v = tuple(v)
            kw[name] = v
        return cls(**kw)

    values = {"standardize_latents": [], **values}
    if isinstance(values.get("train"), dict):
        values["train"] = {"centred_init": False, **values["train"]}
    return build(PickingConfig, values)


def wilson95(k: int, n: int) -> tuple[float, float]:
    """The Wilson score 95% interval of a success rate k / n."""
    if n == 0:
        return 0.0, 1.0
    z = 1.959963984540054
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    # the ends at k = 0 and k = n are exactly 0 and 1 (the closed form rounds them to 1e-17 above 0 or below 1,
    # which put the rate outside its own interval)
    return (0.0 if k == 0 else max(0.0, centre - half)), (1.0 if k == n else min(1.0, centre + half))


def gripper_label(d: float) -> str:
    return f"{d * 100:+.0f} cm"


def _npz_bytes(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


# ------------------------------------------------------------------------------------------------- the stages
def make_data(cfg: PickingConfig, key: jax.Array, progress=None) -> dict:
    """Scenes, images and motions (module docstring, stage 1)."""
    scenes = {name: sample_scenes(jax.random.fold_in(key, STREAM[f"{name}_scenes"]), n)
              for name, n in (("train", cfg.train_scenes), ("eval", cfg.eval_scenes), ("demo", cfg.demo_scenes))}
    reference = picking_robot(0.0, name="reference")
    images = {}
    for name, sc in scenes.items():
        tick = (lambda d, t, name=name: progress(f"render {name}", d, t)) if progress else None
        images[name] = render_scenes(reference, sc, progress=tick)
    grasps = np.array([s.grasp_point for s in scenes["train"]])
    ref_q, ref_ok = grasp_motion(reference, grasps)
    fleet = picking_fleet(cfg.fleet, seed=cfg.seed)
    fleet_q = np.empty((cfg.fleet, cfg.fleet_targets, 14, 7))
    fleet_ok = np.empty((cfg.fleet, cfg.fleet_targets), bool)
    for r, robot in enumerate(fleet):
        fleet_q[r], fleet_ok[r] = grasp_motion(robot, grasps[:cfg.fleet_targets])
        if progress is not None:
            progress("fleet motions", r + 1, cfg.fleet)
    fleet_ok &= ref_ok[None, :cfg.fleet_targets]
    return {"scenes": scenes, "images": images, "ref_q": ref_q, "ref_ok": ref_ok, "fleet_q": fleet_q,
            "fleet_ok": fleet_ok}


def save_data(directory: Path, data: dict) -> None:
    directory.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(directory / "images.npz", _npz_bytes(**data["images"]), overwrite=True)
    atomic_write_bytes(directory / "motions.npz", _npz_bytes(ref_q=data["ref_q"], ref_ok=data["ref_ok"],
                                                             fleet_q=data["fleet_q"], fleet_ok=data["fleet_ok"]),
                       overwrite=True)
    atomic_write_text(directory / "scenes.json", json.dumps(
        {k: [s.to_dict() for s in v] for k, v in data["scenes"].items()}) + "\n", overwrite=True)


def load_data(directory: Path) -> dict | None:
    if not (directory / "scenes.json").exists():
        return None
    stored = json.loads((directory / "scenes.json").read_text())
    scenes = {k: [Scene.from_dict(s) for s in v] for k, v in stored.items()}
    with np.load(directory / "images.npz") as f:
        images = {k: f[k] for k in f.files}
    with np.load(directory / "motions.npz") as f:
        motions = {k: f[k] for k in f.files}
    return {"scenes": scenes, "images": images, **motions}


def train_policy(cfg: PickingConfig, data: dict, key: jax.Array, log=None):
    """The VAE (stage 2) and the CNN sub-policy (stage 3): (vae params, supervised cnn, refined cnn)."""
    reference = picking_robot(0.0, name="reference")
    ok = data["ref_ok"]
    tau = normalize(reference, data["ref_q"][ok])
    vae = train_vae(tau, key=jax.random.fold_in(key, STREAM["vae"]), cfg=cfg.vae,
                    log=(lambda m: log(f"vae step {m['step']}: loss {m['loss']:.4f}")) if log else None)
    alpha = np.asarray(encode(vae, jnp.asarray(tau, jnp.float32))[0])
    if log is not None:
        recon = executed_commands(reference, np.asarray(decode(vae["decoder"], jnp.asarray(alpha)), np.float64))
        miss = np.linalg.norm(reference.fk(recon[:, -1]) - reference.fk(data["ref_q"][ok][:, -1]), axis=-1)
        log(f"vae: reconstructed reference motions end {miss.mean() * 100:.2f} cm (mean) from their grasp points")
    cnn = train_supervised(data["images"]["train"][ok], alpha, key=jax.random.fold_in(key, STREAM["cnn"]),
                           cfg=cfg.cnn,
                           log=(lambda m: log(f"cnn epoch {m['epoch']}: loss {m['loss']:.4f}")) if log else None)
    scenes = [s for s, v in zip(data["scenes"]["train"], ok) if v]
    refined = train_em(cnn, vae["decoder"], reference, scenes, data["images"]["train"][ok],
                       key=jax.random.fold_in(key, STREAM["em"]), cfg=cfg.em,
                       log=(lambda m: log(f"em iteration {m['iteration']}: sampled picks succeed "
                                          f"{m['sample_success']:.0%}")) if log else None)
    return vae, cnn, refined


def task_data(cfg: PickingConfig, data: dict, latents: np.ndarray) -> TaskData:
    """The fleet's meta-training data: latents (fleet_targets, 6) of the scenes, motions, validity, kinematics,
    and the end keypoints (R, N, P, 3) of the task-space term (``cfg.end_keypoints``; the tool point alone,
    (R, N, 3), where 1). Why two points: a top-down grasp needs the tool axis vertical, and the tool point alone
    leaves the decoder free to tilt it. Measured on the previous release's paper run (its data, sub-policy and
    latents; ours, 3 seeds, reference gripper, 200 scenes): with the tool point alone the adapted decoders tilted
    the gripper 7, 17 and 16 degrees on average and hit the table in 1, 51 and 20% of the picks; with both points
    (weight 3, cosine schedule, one restart) 2.6, 1.1 and 2.7 degrees and, with the controller's speed limit
    (:data:`armfleet.picking.sim.MAX_TCP_SPEED`), 2, 0 and 1.5%."""
    fleet = picking_fleet(cfg.fleet, seed=cfg.seed)
    tau = np.stack([normalize(r, data["fleet_q"][i]) for i, r in enumerate(fleet)])
    home, half = (np.stack(a) for a in zip(*(scales(r) for r in fleet)))
    # (R, N, S, P, 3): the keypoints of the last S commands; with S = 1 the last command's (R, N, P, 3), and with
    # P = 1 too the tool point (R, N, 3), the shapes end_loss reads as a pose or a point target
    ends = np.stack([end_keypoints(r, data["fleet_q"][i, :, -cfg.end_steps:], cfg.end_keypoints)
                     for i, r in enumerate(fleet)])
    if cfg.end_steps == 1:
        ends = ends[:, :, 0, 0] if cfg.end_keypoints == 1 else ends[:, :, 0]
    alpha = np.broadcast_to(latents[None], (cfg.fleet, *latents.shape))
    return TaskData(alpha, tau, data["fleet_ok"].astype(np.float32), kin=stack_params(fleet), home=home, half=half,
                    ends=ends)


def latent_standardizer(fleet_latents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and spread (6,) of the fleet's training latents (N, 6); a constant component keeps spread 1."""
    fleet_latents = np.asarray(fleet_latents, np.float64)
    mean, sd = fleet_latents.mean(axis=0), fleet_latents.std(axis=0)
    return mean, np.where(sd > 1e-8, sd, 1.0)


def meta_latents(cfg: PickingConfig, latents: dict, method: str) -> dict:
    """The latents (per split: train, eval, demo; (N, 6) each) as ``method``'s meta-learner sees them: for a
    method in ``cfg.standardize_latents`` every split mapped by the one affine map that standardises the fleet's
    training latents (the first ``fleet_targets`` training scenes), else unchanged. The no-adaptation decoder and
    EM keep the CNN's own latents (they are the VAE's latent space).

    Why: the CNN regresses the VAE encoder's means, whose components sit off centre (offsets of -0.8 to 4.8 against
    spreads of 0.3-1.4 on the previous release's paper run), so 1-4 of a decoder's 8 hidden ReLU units start dead
    and a meta-training can stay stuck (``benchmarks/picking_dead_units.py``). Measured on that run's data and CNN
    (``benchmarks/picking_meta_variants.py --variant base``; ours, restart 0's keys of each of 3 seeds): final
    training losses 4.12 / 4.50 / 3.98 against the run's own restart 0 (raw latents) 5.08 / 364.9 / 4.43, and
    98.5-99.5% of the picks on the +0 and +2 cm grippers against 81-99%. MAML is the other way round, so it keeps
    the CNN's latents: on this release's paper run with MAML standardised too, its final training losses were
    16.0 / 42.8 / 20.2 (5.3-9.6 on raw latents) and it picked 54.5-76% (README, picking section)."""
    if method not in cfg.standardize_latents:
        return latents
    mean, sd = latent_standardizer(latents["train"][:cfg.fleet_targets])
    return {k: ((np.asarray(v, np.float64) - mean) / sd).astype(np.float32) for k, v in latents.items()}


def eval_key(key: jax.Array, gripper: float) -> jax.Array:
    """The adaptation key of one test gripper (m) from the run key: row r of the evaluation (a method) adapts
    with ``fold_in(eval_key(...), r)`` and its seed s with a further ``fold_in(., s)`` (:func:`policy_commands`)."""
    return jax.random.fold_in(jax.random.fold_in(key, STREAM["adapt"]), int(round(gripper * 1000)) + 100)


def restart_keys(key: jax.Array, seeds: int, restarts: int) -> jax.Array:
    """Keys (seeds * restarts,) of the meta-trainings, seed-major: restart 0 of seed s is ``fold_in(k, s)`` (what a
    run without restarts trains), restart r > 0 is ``fold_in(fold_in(k, s), 1000 + r)``."""
    base = jax.random.fold_in(key, STREAM["meta"])
    out = []
    for s in range(seeds):
        k = jax.random.fold_in(base, s)
        out += [k] + [jax.random.fold_in(k, 1000 + r) for r in range(1, restarts)]
    return jnp.stack(out)


def select_restarts(final_losses, seeds: int, restarts: int) -> np.ndarray:
    """Per training seed, the index (into the seeds * restarts runs) of the restart with the lowest final
    meta-training loss: model selection on the training robots' own loss, never on a test robot."""
    losses = np.asarray(final_losses, np.float64).reshape(seeds, restarts)
    return np.arange(seeds) * restarts + np.argmin(losses, axis=1)


def meta_train(cfg: PickingConfig, method: str, data: TaskData, key: jax.Array, log=None, keys=None):
    """Stage 4: params of ``method`` with a leading axis of ``cfg.seeds`` training runs, each the best of
    ``cfg.restarts`` restarts by its final training loss (the mean over the last tenth of the epochs), and the
    final losses of every restart (seeds, restarts). All seeds x restarts trainings run vmapped in one program.
    ``keys`` (seeds * restarts,), seed-major: the trainings' keys instead of :func:`restart_keys` of ``key``."""
    n = cfg.seeds * cfg.restarts
    keys = restart_keys(key, cfg.seeds, cfg.restarts) if keys is None else keys
    if len(keys) != n:
        raise ConfigError(f"{len(keys)} training keys for {cfg.seeds} seeds x {cfg.restarts} restarts")
    ids = np.tile(np.arange(cfg.fleet), (n, 1))
    every = max(1, cfg.train.epochs // 5)
    history = []

    def record(m):
        history.append(m["loss"])
        if log is not None and m["epoch"] % every == 0:
            log(f"{method} epoch {m['epoch']}: loss {np.round(m['loss'], 4).tolist()}")

    params = meta_train_runs(MethodConfig(method=method), cfg.train, data, ids, keys=keys, log=record)
    tail = max(1, len(history) // 10)
    final = np.mean(np.asarray(history[-tail:], np.float64), axis=0)
    chosen = select_restarts(final, cfg.seeds, cfg.restarts)
    return run_params(params, chosen), final.reshape(cfg.seeds, cfg.restarts)


def demonstrations(robot, data: dict, latents_demo: np.ndarray) -> tuple[Support, np.ndarray]:
    """The 5 demonstrations of ``robot``: its true motions in the first demonstration scenes it can grasp
    (kinesthetic teaching records the real robot), with the CNN's latents of their images."""
    grasps = np.array([s.grasp_point for s in data["scenes"]["demo"]])
    q, ok = grasp_motion(robot, grasps)
    idx = np.flatnonzero(ok)[:SHOTS]
    if len(idx) < SHOTS:
        raise ConfigError(f"only {len(idx)} of {len(grasps)} demonstration scenes are graspable by {robot.name}")
    return Support(jnp.asarray(latents_demo[idx], jnp.float32), jnp.asarray(normalize(robot, q[idx]), jnp.float32)), idx


def policy_commands(cfg: PickingConfig, method: str, params, robot, support: Support, latents_eval, key):
    """Commands (S, E, 14, 7) of each training seed's adapted policy (the best of ``cfg.samples`` sampled
    policies by support loss) for the evaluation latents (E, 6), executed (clipped) on ``robot``."""
    mcfg = MethodConfig(method=method)
    out = []
    for s in range(cfg.seeds):
        p = run_params(params, s)
        states, losses = adapt_samples(p, support, jax.random.fold_in(key, s), mcfg, n=cfg.samples)
        state = best_sample(states, losses)
        tau = predict_many(p, jax.tree_util.tree_map(lambda a: a[None], state), latents_eval, mcfg)[0]
        out.append(executed_commands(robot, np.asarray(tau, np.float64)))
    return np.stack(out)


def pick_all(gripper: float, scenes: list[Scene], commands: np.ndarray) -> list[list[dict]]:
    """Physics of one test gripper: commands (P, E, 14, 7) of P policies for E scenes -> P x E pick results.
    The lift macro uses the controller's model of the arm, the nominal description; one simulator per scene."""
    robot = picking_robot(gripper)
    controller = picking_robot(0.0)
    out = [[None] * len(scenes) for _ in range(commands.shape[0])]
    lifts = lift_motion(controller, commands[:, :, -1].reshape(-1, 7)).reshape(commands.shape[:2] + (7,))
    for e, scene in enumerate(scenes):
        sim = PickSim(robot, scene)
        for p in range(commands.shape[0]):
            r = sim.run(commands[p, e], lifts[p, e])
            error = float(np.linalg.norm(robot.fk(commands[p, e, -1]) - scene.grasp_point))
            out[p][e] = {**dataclasses.asdict(r), "grasp_error": error}
    return out


def summarize(picks: list[dict]) -> dict:
    k, n = sum(p["success"] for p in picks), len(picks)
    lo, hi = wilson95(k, n)
    return {"success": k / n, "wilson95": [lo, hi], "picks": n,
            "grasp_error_cm": float(np.mean([p["grasp_error"] for p in picks]) * 100),
            "collisions": int(sum(p["collision"] for p in picks))}


# ------------------------------------------------------------------------------------------------- the run
class PickingRun:
    """The run directory of one config; every stage's output cached in it (module docstring). A stage records the
    fingerprint of everything it depends on (its own settings and its inputs' fingerprints): a rerun with the same
    settings loads it, a rerun that changed a stage's settings recomputes that stage and the ones after it."""

    def __init__(self, out: Path, cfg: PickingConfig, *, overwrite: bool = False, log=None, progress=None):
        self.out, self.cfg, self.log, self.progress = Path(out), cfg, log or (lambda m: None), progress
        self.key = jax.random.PRNGKey(cfg.seed)
        if overwrite or not is_resumable(self.out, RUN_KIND):
            start_resumable(self.out, RUN_KIND, overwrite=overwrite)
        atomic_write_text(self.out / "config.json", json.dumps(config_dict(cfg), indent=1) + "\n", overwrite=True)
        c = config_dict(cfg)
        self.fp = {"data": {k: c[k] for k in ("fleet", "train_scenes", "fleet_targets", "eval_scenes", "demo_scenes",
                                              "seed")}}
        # EM's reward is the simulated pick: the simulator's execution settings are part of the stage
        self.fp["policy"] = {"data": self.fp["data"], "vae": c["vae"], "cnn": c["cnn"], "em": c["em"],
                             "max_tcp_speed": MAX_TCP_SPEED}

    def _cached(self, directory: Path, fingerprint: dict) -> bool:
        f = directory / "fingerprint.json"
        return f.exists() and json.loads(f.read_text()) == json.loads(json.dumps(fingerprint))

    def _stamp(self, directory: Path, fingerprint: dict) -> None:
        directory.mkdir(parents=True, exist_ok=True)
        atomic_write_text(directory / "fingerprint.json", json.dumps(fingerprint) + "\n", overwrite=True)

    def data(self) -> dict:
        directory = self.out / "data"
        if self._cached(directory, self.fp["data"]):
            return load_data(directory)
        t = time.perf_counter()
        d = make_data(self.cfg, self.key, progress=self.progress)
        save_data(directory, d)
        self._stamp(directory, self.fp["data"])
        self.log(f"data: {sum(len(v) for v in d['scenes'].values())} scenes rendered, "
                 f"{int(d['ref_ok'].sum())} reference and {int(d['fleet_ok'].sum())} fleet motions "
                 f"({time.perf_counter() - t:.0f} s)")
        return d

    def policy(self, data: dict):
        ck = self.out / "models"
        vae_t, cnn_t = init_vae(jax.random.PRNGKey(0), self.cfg.vae), init_cnn(jax.random.PRNGKey(0))
        if self._cached(ck / "cnn", self.fp["policy"]):
            return (load_checkpoint(ck / "vae", vae_t, kind="picking-vae"),
                    load_checkpoint(ck / "cnn", cnn_t, kind="picking-cnn"))
        t = time.perf_counter()
        vae, cnn_sup, cnn = train_policy(self.cfg, data, self.key, log=self.log)
        save_checkpoint(ck / "vae", vae, kind="picking-vae", config={"vae": dataclasses.asdict(self.cfg.vae)},
                        overwrite=True)
        save_checkpoint(ck / "cnn-supervised", cnn_sup, kind="picking-cnn", config={}, overwrite=True)
        save_checkpoint(ck / "cnn", cnn, kind="picking-cnn", config={"em": dataclasses.asdict(self.cfg.em)},
                        overwrite=True)
        self._stamp(ck / "cnn", self.fp["policy"])
        self.log(f"sub-policy trained ({time.perf_counter() - t:.0f} s)")
        return vae, cnn

    def latents(self, cnn, data: dict) -> dict:
        return {k: predict_latents(cnn, v) for k, v in data["images"].items()}

    def method_fp(self, method: str) -> dict:
        c = config_dict(self.cfg)
        return {"policy": self.fp["policy"], "method": method, "train": c["train"], "seeds": c["seeds"],
                "restarts": c["restarts"], "end_keypoints": c["end_keypoints"],
                # end_steps only where it is not 1: runs made before the setting existed (S = 1) still resume
                **({"end_steps": c["end_steps"]} if c["end_steps"] != 1 else {}),
                # likewise standardize_latents only where it applies: runs made before it existed resume without it
                **({"standardize_latents": True} if method in c["standardize_latents"] else {})}

    def method(self, method: str, data: dict, latents: dict):
        ck = self.out / "models" / method
        template = jax.eval_shape(jax.vmap(lambda k: init(k, MethodConfig(method=method))),
                                  jax.random.split(jax.random.PRNGKey(0), self.cfg.seeds))  # shapes only
        if self._cached(ck, self.method_fp(method)):
            return load_checkpoint(ck, template, kind="picking-meta")
        t = time.perf_counter()
        seen = meta_latents(self.cfg, latents, method)
        params, final = meta_train(self.cfg, method, task_data(self.cfg, data, seen["train"][:self.cfg.fleet_targets]),
                                   self.key, log=self.log)
        about = {}
        if method in self.cfg.standardize_latents:  # the map meta_latents applied, for whoever reads the model
            mean, sd = latent_standardizer(latents["train"][:self.cfg.fleet_targets])
            about = {"latent_mean": mean.tolist(), "latent_sd": sd.tolist()}
        save_checkpoint(ck, params, kind="picking-meta", overwrite=True,
                        config={"method": method, "final_loss_per_restart": final.tolist(), **about})
        self._stamp(ck, self.method_fp(method))
        self.log(f"{method} meta-trained, {self.cfg.seeds} seeds x {self.cfg.restarts} restarts, final losses "
                 f"{np.round(final, 3).tolist()} ({time.perf_counter() - t:.0f} s)")
        return params

    def _eval_path(self, gripper: float) -> Path:
        return self.out / "eval" / f"gripper{gripper * 100:+.0f}cm.json"

    def _eval_fp(self, gripper: float, methods) -> dict:
        return {"methods": [self.method_fp(m) for m in methods], "samples": self.cfg.samples, "gripper": gripper}

    def cached_eval(self, gripper: float, methods) -> dict | None:
        path = self._eval_path(gripper)
        if path.exists() and self._cached(path.with_suffix(""), self._eval_fp(gripper, methods)):
            return json.loads(path.read_text())
        return None

    def eval_commands(self, gripper: float, data: dict, vae, latents: dict, methods: dict):
        """Every evaluated policy's commands (P, E, 14, 7) on one test gripper, its rows (method, seed) and
        the demonstration scenes: the 20 sampled policies of every method and seed adapted to the gripper's 5
        demonstrations (the best kept), no adaptation, and the scripted motion."""
        robot = picking_robot(gripper)
        key = eval_key(self.key, gripper)
        rows, commands = [], []
        support, demo_idx = demonstrations(robot, data, latents["demo"])
        for name, params in methods.items():
            seen = meta_latents(self.cfg, latents, name)
            shots = support._replace(alpha=jnp.asarray(seen["demo"][demo_idx], jnp.float32))
            c = policy_commands(self.cfg, name, params, robot, shots, seen["eval"],
                                jax.random.fold_in(key, len(rows)))
            rows += [(name, s) for s in range(self.cfg.seeds)]
            commands.append(c)
        tau = np.asarray(decode(vae["decoder"], jnp.asarray(latents["eval"], jnp.float32)), np.float64)
        commands.append(executed_commands(robot, tau)[None])
        rows.append(("no_adaptation", 0))
        scripted, ok = grasp_motion(robot, np.array([s.grasp_point for s in data["scenes"]["eval"]]))
        commands.append(scripted[None])
        rows.append(("scripted", 0))
        return np.concatenate(commands), rows, demo_idx

    def save_eval(self, gripper: float, methods, commands, rows, demo_idx, picks) -> dict:
        path = self._eval_path(gripper)
        result = {"gripper_m": gripper, "demo_scenes": demo_idx.tolist(),
                  "rows": [{"method": m, "seed": s, "picks": p} for (m, s), p in zip(rows, picks)]}
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(path.with_suffix(".npz"), _npz_bytes(commands=commands), overwrite=True)
        atomic_write_text(path, json.dumps(result) + "\n", overwrite=True)
        self._stamp(path.with_suffix(""), self._eval_fp(gripper, methods))
        return result


def open_run(directory: Path) -> tuple[PickingConfig, dict, dict, dict, dict]:
    """A picking run's config, data, VAE, CNN and the CNN's latents per split (train, eval, demo; (N, 6) each):
    what analyses of a run start from (``benchmarks/picking_*.py``). Needs the run's data and sub-policy stages."""
    directory = Path(directory)
    if marked_kind(directory) != RUN_KIND or not (directory / "models" / "cnn").exists():
        raise ConfigError(f"{directory} is not a picking run with a trained sub-policy: give the --out of "
                          f"armfleet reproduce --experiment picking")
    cfg = config_from_dict(json.loads((directory / "config.json").read_text()))
    data = load_data(directory / "data")
    vae = load_checkpoint(directory / "models" / "vae", init_vae(jax.random.PRNGKey(0), cfg.vae), kind="picking-vae")
    cnn = load_checkpoint(directory / "models" / "cnn", init_cnn(jax.random.PRNGKey(0)), kind="picking-cnn")
    latents = {k: np.asarray(predict_latents(cnn, v)) for k, v in data["images"].items()}
    return cfg, data, vae, cnn, latents


def pick_unit(gripper: float, scenes: list[dict], commands: np.ndarray) -> list[list[dict]]:
    """One work unit of the evaluation (an executor's, e.g. a Ray task): :func:`pick_all` on plain data."""
    return pick_all(gripper, [Scene.from_dict(s) for s in scenes], commands)


def evaluate(run: PickingRun, data: dict, vae, latents: dict, methods: dict, executor=None) -> list[dict]:
    """Stage 5 for every test gripper: the commands here, the physics as ``chunks`` units per gripper on
    ``executor`` (default this process), each gripper saved once its picks are in."""
    from armfleet.executors import LocalExecutor

    executor = executor or LocalExecutor()
    cfg, evals, pending, units = run.cfg, {}, {}, []
    for g in cfg.grippers:
        if (cached := run.cached_eval(g, methods)) is not None:
            evals[g] = cached
            continue
        commands, rows, demo_idx = run.eval_commands(g, data, vae, latents, methods)
        pending[g] = (commands, rows, demo_idx, [[None] * cfg.eval_scenes for _ in rows])
        for chunk in np.array_split(np.arange(cfg.eval_scenes), min(4, cfg.eval_scenes)):
            units.append((g, chunk, ([data["scenes"]["eval"][e].to_dict() for e in chunk], commands[:, chunk])))
    t = time.perf_counter()
    left = {g: sum(1 for u in units if u[0] == g) for g in pending}
    for i, picks in executor.map(pick_unit, [(g, *args) for g, _, args in units],
                                 describe=lambda i: f"picks of gripper {gripper_label(units[i][0])}"):
        g, chunk, _ = units[i]
        commands, rows, demo_idx, table = pending[g]
        for p in range(len(rows)):
            for j, e in enumerate(chunk):
                table[p][e] = picks[p][j]
        left[g] -= 1
        if left[g] == 0:
            evals[g] = run.save_eval(g, methods, commands, rows, demo_idx, table)
            run.log(f"gripper {gripper_label(g)}: {len(rows)} policies x {cfg.eval_scenes} picks "
                    f"({time.perf_counter() - t:.0f} s since the evaluation started)")
    return [evals[g] for g in cfg.grippers]


def results_table(cfg: PickingConfig, evals: list[dict]) -> dict:
    """results.json's body: per gripper and method, pooled success with its Wilson interval, the per-seed rates
    and their mean with the t interval across seeds, the grasp-point error."""
    out = {}
    for ev in evals:
        by_method = {}
        for row in ev["rows"]:
            by_method.setdefault(row["method"], []).append(row)
        g = {}
        for m, rows in by_method.items():
            pooled = summarize([p for r in rows for p in r["picks"]])
            per_seed = [summarize(r["picks"])["success"] for r in rows]
            mean, lo, hi = mean_ci95(per_seed)
            # a rate's interval ends inside [0, 1] (the t interval of 3 spread seeds reaches past 1)
            g[m] = {**pooled, "per_seed": per_seed, "seed_mean": mean, "seed_ci95": [max(0.0, lo), min(1.0, hi)]}
        out[gripper_label(ev["gripper_m"])] = g
    return out


def run_picking(out: Path, cfg: PickingConfig, *, preset: str, overwrite: bool = False, log=None, progress=None,
                command: str | None = None, executor=None) -> dict:
    """The whole experiment (module docstring); returns results.json's content."""
    from armfleet.picking.report import write_outputs

    t0 = time.perf_counter()
    run = PickingRun(out, cfg, overwrite=overwrite, log=log, progress=progress)
    data = run.data()
    vae, cnn = run.policy(data)
    latents = run.latents(cnn, data)
    methods = {m: run.method(m, data, latents) for m in cfg.methods}
    evals = evaluate(run, data, vae, latents, methods, executor=executor)
    results = {"experiment": "picking", "preset": preset, "command": command, "config": config_dict(cfg),
               "grippers": results_table(cfg, evals), "wall_s_this_invocation": time.perf_counter() - t0}
    write_outputs(run, data, evals, results)
    return results
