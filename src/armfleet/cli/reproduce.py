"""``armfleet reproduce``: the paper's whole evaluation, resumable."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Literal

from rich.table import Table

from armfleet.cli.common import err, out, progress_bar
from armfleet.data import TargetConfig
from armfleet.eval import PRESETS, reproduce


@dataclasses.dataclass(frozen=True)
class Reproduce:
    """Run scenarios (a)-(d) for ours, MAML, VERSA, AVI, no-adaptation and oracle; write results and report."""

    out: Path
    preset: Literal["quick", "paper"] = "quick"
    per_platform: int | None = None
    """override the preset's robots per platform"""
    targets: int | None = None
    """override the preset's targets"""
    epochs: int | None = None
    """override the preset's meta-training epochs"""
    n_test: int | None = None
    """override the novel robots per platform"""
    methods: str | None = None
    """comma-separated subset of ours,maml,versa,avi"""
    scenarios: str | None = None
    """comma-separated subset of a,b,c,d10,d20"""
    seed: int = 0

    def config(self):
        cfg = PRESETS[self.preset]
        data = cfg.data
        if self.per_platform is not None:
            data = dataclasses.replace(data, per_platform=self.per_platform)
        if self.targets is not None:
            data = dataclasses.replace(data, targets=TargetConfig(count=self.targets))
        changes = {"data": data, "seed": self.seed}
        if self.epochs is not None:
            changes["train"] = dataclasses.replace(cfg.train, epochs=self.epochs)
        if self.n_test is not None:
            changes["n_test"] = self.n_test
        if self.methods:
            changes["methods"] = tuple(m.strip() for m in self.methods.split(",") if m.strip())
        if self.scenarios:
            changes["scenarios"] = tuple(s.strip() for s in self.scenarios.split(",") if s.strip())
        return dataclasses.replace(cfg, **changes)

    def run(self) -> None:
        start = time.perf_counter()
        with progress_bar() as update:
            results = reproduce(self.out, self.config(), preset=self.preset, progress=update,
                                log=lambda msg: err.log(msg))
        err.print(f"finished in {time.perf_counter() - start:.0f} s: {self.out / 'report.md'}")
        print_table(results)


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
