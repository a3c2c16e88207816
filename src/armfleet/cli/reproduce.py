"""``armfleet reproduce``: the paper's whole evaluation, resumable."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Annotated, Literal

import tyro
from rich.table import Table

from armfleet.cli.common import command_line, err, executor_config, out, progress_bar
from armfleet.data import TargetConfig
from armfleet.errors import ConfigError
from armfleet.eval import PRESETS, reproduce
from armfleet.eval.reproduce import RUN_KIND, VARIANTS
from armfleet.executors import make_executor
from armfleet.io import check_directory, is_resumable


@dataclasses.dataclass(frozen=True)
class Reproduce:
    """Run scenarios (a)-(d) for ours and the baselines (MAML, VERSA, AVI; blr), no-adaptation, the oracle and
    calibrated IK; write results and report. An interrupted run resumes where it stopped when run again with the
    same options."""

    out: Path
    """the run directory: new, or an earlier run of the same options, which resumes where it stopped"""
    experiment: Literal["reaching", "picking"] = "reaching"
    """reaching: scenarios (a)-(d) of Sec. V-B/C; picking: the visuomotor picking of Sec. V-D (a YuMi in MuJoCo
    picks from camera images, adapted to four gripper lengths; needs pip install 'armfleet[picking]'); the other
    options below are the reaching experiment's, except --preset, --seed, --seeds, --methods and --overwrite"""
    preset: Literal["quick", "paper", "tiny"] = "quick"
    """quick: a smoke run of the whole protocol at reduced size (4 x 24 robots, 150 epochs, one training seed,
    scenarios a, b, c, d20, ours and MAML; about 1.5 min on 2 cores; its numbers say nothing about the method);
    paper: the paper's sizes (400 robots, 200 targets, 1000 epochs; 3 training seeds, scenarios a, b, c, d20, the
    paper's four methods and blr, the ablation; 30-45 min on 2 cores, see results/paper/report.md);
    with --experiment picking the sizes of armfleet.picking.PICKING_PRESETS
    (quick a few minutes, paper about 35 min on 2 cores; tiny: the tests' toy run, picking only)"""
    per_platform: Annotated[int | None, tyro.conf.arg(metavar="INT")] = None
    """override the preset's robots per platform"""
    targets: Annotated[int | None, tyro.conf.arg(metavar="INT")] = None
    """override the preset's targets"""
    epochs: Annotated[int | None, tyro.conf.arg(metavar="INT")] = None
    """override the preset's meta-training epochs"""
    n_test: Annotated[int | None, tyro.conf.arg(metavar="INT")] = None
    """override the novel robots per platform"""
    vae_steps: Annotated[int | None, tyro.conf.arg(metavar="INT")] = None
    """override the preset's VAE training steps"""
    em_iterations: Annotated[int | None, tyro.conf.arg(metavar="INT")] = None
    """override the preset's EM iterations of the sub-policy"""
    oracle_steps: Annotated[int | None, tyro.conf.arg(metavar="INT")] = None
    """override the preset's Adam steps of the oracle decoders (fitted with early stopping on a held-out part)"""
    methods: Annotated[str | None, tyro.conf.arg(metavar="LIST")] = None
    """comma-separated subset of ours,maml,versa,avi,blr (default: the preset's; quick: ours,maml; paper: the
    paper's four and blr)"""
    scenarios: Annotated[str | None, tyro.conf.arg(metavar="LIST")] = None
    """comma-separated subset of a,b,c,d10,d20"""
    ablation: Annotated[str | None, tyro.conf.arg(metavar="LIST")] = None
    """the ablation study: comma-separated variants of ours trained in scenario (b) beside it (ours-paper is the
    paper's protocol), all, or none; see armfleet.eval.reproduce.VARIANTS"""
    labels: Annotated[Literal["encoder", "policy"] | None, tyro.conf.arg(metavar="{encoder,policy}")] = None
    """override how the meta-learners' trajectories get their action latents: encoder (the paper's Sec. IV-D)
    or policy (alpha' = pi(end position))"""
    end_weight: Annotated[float | None, tyro.conf.arg(metavar="FLOAT")] = None
    """override the weight of the task-space term of the meta-training loss (0: the paper's Eq. 4 alone)"""
    seed: int = 0
    """seed of the dataset, the trainings, the demonstrations and the samples"""
    seeds: Annotated[int | None, tyro.conf.arg(metavar="INT")] = None
    """training seeds (default: the preset's, 3 for paper and 1 for quick): every scenario x method is trained and
    evaluated this many times (other initialisations, demonstrations and samples; same data, VAE and sub-policy)
    and reported with its interval across seeds"""
    overwrite: bool = False
    """start afresh in a run directory that holds a run of another config"""
    executor: Literal["processes", "local", "ray"] = "processes"
    """where the units run (the scenario x method x seed grid; the dataset's shards too on a Ray cluster at
    --address, otherwise in this process on every core; with --experiment picking, the evaluation's physics, 4
    units per gripper): processes (--workers worker processes of this machine, default one per core), local (this
    process, one unit after another) or ray (Ray tasks; pip install ray); the results are the same with each"""
    address: Annotated[str | None, tyro.conf.arg(metavar="ADDR")] = None
    """with --executor ray: an existing Ray cluster (auto or HOST:PORT); default a local cluster of --workers"""
    workers: Annotated[int | None, tyro.conf.arg(metavar="INT")] = None
    """worker processes (--executor processes) or CPUs of the local Ray cluster (--executor ray, no --address);
    default one per core"""

    def picking_config(self):
        from armfleet.picking import PICKING_PRESETS

        reaching_only = [name for name in ("per_platform", "targets", "epochs", "n_test", "vae_steps", "em_iterations",
                                           "oracle_steps", "scenarios", "ablation", "labels", "end_weight")
                         if getattr(self, name) is not None]
        if reaching_only:
            raise ConfigError(f"--{reaching_only[0].replace('_', '-')} is an option of the reaching experiment: leave "
                              "it out with --experiment picking")
        cfg = dataclasses.replace(PICKING_PRESETS[self.preset], seed=self.seed)
        if self.seeds is not None:
            cfg = dataclasses.replace(cfg, seeds=self.seeds)
        if self.methods:
            cfg = dataclasses.replace(cfg, methods=tuple(m.strip() for m in self.methods.split(",") if m.strip()))
        return cfg

    def config(self):
        if self.preset == "tiny":
            raise ConfigError("--preset tiny exists for --experiment picking only (the tests' toy run): use quick "
                              "or paper")
        cfg = PRESETS[self.preset]
        data = cfg.data
        if self.per_platform is not None:
            data = dataclasses.replace(data, per_platform=self.per_platform)
        if self.targets is not None:
            data = dataclasses.replace(data, targets=TargetConfig(count=self.targets))
        changes = {"data": data, "seed": self.seed}
        if self.seeds is not None:
            changes["seeds"] = self.seeds
        train = cfg.train
        if self.epochs is not None:
            train = dataclasses.replace(train, epochs=self.epochs)
        if self.end_weight is not None:
            train = dataclasses.replace(train, end_weight=self.end_weight)
        changes["train"] = train
        if self.labels is not None:
            changes["labels"] = self.labels
        if self.ablation is not None:  # "" or "none": no ablation rows
            names = [v.strip() for v in self.ablation.split(",") if v.strip()]
            changes["ablation"] = (tuple(VARIANTS) if names == ["all"] else () if names in ([], ["none"])
                                   else tuple(names))
        if self.n_test is not None:
            changes["n_test"] = self.n_test
        if self.vae_steps is not None:
            changes["vae"] = dataclasses.replace(cfg.vae, steps=self.vae_steps)
        if self.em_iterations is not None:
            changes["policy"] = dataclasses.replace(cfg.policy, iterations=self.em_iterations)
        if self.oracle_steps is not None:
            changes["oracle"] = dataclasses.replace(cfg.oracle, steps=self.oracle_steps)
        if self.methods:
            changes["methods"] = tuple(m.strip() for m in self.methods.split(",") if m.strip())
        if self.scenarios:
            changes["scenarios"] = tuple(s.strip() for s in self.scenarios.split(",") if s.strip())
        return dataclasses.replace(cfg, **changes)

    def run(self) -> None:
        if self.experiment == "picking":
            return self.run_picking()
        cfg = self.config()  # every option checked before anything is written
        ex_cfg = executor_config(self.executor, self.address, self.workers)
        if not is_resumable(self.out, RUN_KIND):  # refuse a wrong --out before starting Ray
            check_directory(self.out, RUN_KIND, overwrite=self.overwrite)
        start = time.perf_counter()
        executor = make_executor(ex_cfg)  # Ray starts before this process runs any JAX computation
        with progress_bar() as update:
            results = reproduce(self.out, cfg, preset=self.preset, progress=update, log=lambda msg: err.log(msg),
                                overwrite=self.overwrite, command=command_line(), executor=executor)
        err.print(f"finished in {time.perf_counter() - start:.0f} s: {self.out / 'report.md'}")
        print_table(results)

    def run_picking(self) -> None:
        from armfleet.picking import PICKING_RUN_KIND, run_picking

        cfg = self.picking_config()
        ex_cfg = executor_config(self.executor, self.address, self.workers)
        if not is_resumable(self.out, PICKING_RUN_KIND):
            check_directory(self.out, PICKING_RUN_KIND, overwrite=self.overwrite)
        start = time.perf_counter()
        executor = make_executor(ex_cfg)  # Ray starts before this process runs any JAX computation
        with progress_bar() as update:
            results = run_picking(self.out, cfg, preset=self.preset, overwrite=self.overwrite,
                                  log=lambda msg: err.log(msg), progress=update, command=command_line(),
                                  executor=executor)
        err.print(f"finished in {time.perf_counter() - start:.0f} s: {self.out / 'report.md'}")
        table = Table(title=f"picking success (%) [Wilson 95%], preset {results['preset']}")
        grippers = list(results["grippers"])
        table.add_column("method")
        for g in grippers:
            table.add_column(f"gripper {g}", justify="right")
        for m in results["grippers"][grippers[0]]:
            table.add_row(m, *(f"{results['grippers'][g][m]['success'] * 100:.1f} "
                               f"[{results['grippers'][g][m]['wilson95'][0] * 100:.0f}, "
                               f"{results['grippers'][g][m]['wilson95'][1] * 100:.0f}]" for g in grippers))
        out.print(table)


def print_table(results: dict) -> None:
    scenarios = list(results["scenarios"])
    methods = list(next(iter(results["scenarios"].values()))["methods"])
    table = Table(title=f"mean reaching error (cm), preset {results['preset']}")
    table.add_column("method")
    for s in scenarios:
        table.add_column(s, justify="right")
    for m in methods:
        table.add_row(m, *(f"{results['scenarios'][s]['methods'][m]['mean_cm']:.2f}" for s in scenarios))
    out.print(table)
