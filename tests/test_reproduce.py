"""`armfleet reproduce` end to end on a tiny preset, resuming an interrupted run, and its grid units' results
the same in worker processes (the CLI's default executor) as in this process."""

import dataclasses
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import sigkill_when

from armfleet.eval import mean_ci95, novel_robots, splits
from armfleet.robots import make_fleet

ARMFLEET = str(Path(sys.executable).with_name("armfleet"))
# the whole protocol at toy size: these tests check the pipeline's structure, resumption and files, not accuracy
# (one novel robot per platform: 4 test robots in every scenario)
# Its scenarios and methods are the quick preset's own: a, b, c, d20 and ours, MAML. VERSA and AVI (sampled
# policies as ours', each a step program of its own per number of runs) and scenario d10 go through the same
# pipeline in the slow test below; in the default suite VERSA and AVI meta-train and predict in test_learning, and
# d10's split is test_scenarios_never_train_on_test_robots' (VERSA and AVI cost this run about 35 of its 180
# core-seconds on 2 cores, measured with the busy core-seconds of /proc/stat)
TINY_OPTIONS = {"preset": "quick", "per_platform": 22, "targets": 24, "epochs": 2, "vae_steps": 200,
                "em_iterations": 10, "oracle_steps": 100, "n_test": 1,
                "scenarios": "a,b,c,d20", "methods": "ours,maml"}  # as the CLI reads them (Reproduce's fields)


def cli_options(options: dict) -> list[str]:
    """``{"per_platform": 22}`` -> ``["--per-platform", "22"]``: Reproduce's fields as the command line gives them."""
    return [a for name, value in options.items() for a in (f"--{name.replace('_', '-')}", str(value))]


TINY = cli_options(TINY_OPTIONS)


def test_mean_ci95():
    m, lo, hi = mean_ci95([1.0, 2.0, 3.0, 4.0])
    assert m == 2.5 and lo < m < hi
    # t(0.975) from a printed table: 3.182 at 3 degrees of freedom, 2.040 at 31 (the old code's 1.960 was wrong)
    assert hi - m == pytest.approx(3.182 * np.std([1, 2, 3, 4], ddof=1) / 2, rel=2e-4)
    x = np.arange(32.0)
    m, lo, hi = mean_ci95(x)
    assert hi - m == pytest.approx(2.040 * np.std(x, ddof=1) / np.sqrt(32), rel=5e-4)
    assert mean_ci95([2.0]) == (2.0, 2.0, 2.0)


def test_scenarios_never_train_on_test_robots():
    robots = make_fleet(("yumi", "gen3", "panda", "baxter"), 25, seed=0)
    tests = {i for ids in novel_robots(robots, 3).values() for i in ids}
    for scenario, n_splits in (("a", 4), ("b", 1), ("c", 4), ("d10", 4), ("d20", 4)):
        parts = splits(robots, scenario, 3)
        assert len(parts) == n_splits
        for s in parts:
            assert not tests & set(s.train)
            assert len({len(p.train) for p in parts}) == 1
    for s in splits(robots, "c", 3):
        excluded = robots[s.test[0]].platform
        assert all(robots[i].platform != excluded for i in s.train)
    for s in splits(robots, "d10", 3):
        excluded = robots[s.test[0]].platform
        assert sum(robots[i].platform == excluded for i in s.train) == 10


def test_tiny_preset_end_to_end_after_an_interruption_and_its_units_equal_in_this_process(tmp_path):
    # one tiny run serves three checks (the pipeline's outputs, resuming without redoing units, and the grid's
    # units the same wherever they run): it is killed as soon as its first unit is written, then rerun to the end
    out = tmp_path / "run"
    args = [ARMFLEET, "reproduce", "--out", str(out), *TINY, "--ablation", "ours-paper"]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    first = out / "units" / "a" / "ours" / "seed-0" / "eval.json"
    assert sigkill_when(proc, first, poll=0.2), "the first unit never finished"
    assert not (out / "results.json").exists(), "the run finished before it could be interrupted"
    stamp = first.stat().st_mtime_ns
    data_stamp = (out / "data" / "manifest.json").stat().st_mtime_ns
    run = subprocess.run(args, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-2000:]
    assert first.stat().st_mtime_ns == stamp
    assert (out / "data" / "manifest.json").stat().st_mtime_ns == data_stamp
    assert "a/ours/seed-0: done, skipped" in run.stderr and "dataset: done, skipped" in run.stderr
    assert not list(out.rglob(".*.tmp")) and not list(out.rglob(".model.*"))
    results = json.loads((out / "results.json").read_text())
    # the ablation row: ours under the paper's protocol, trained in (b) beside the run's ours
    assert results["ablation"]["ours-paper"]["mean_cm"] > 0 and (out / "units" / "b" / "ours-paper").is_dir()
    assert "## Ablation" in (out / "report.md").read_text()
    check_results(out, run, ("ours", "maml"), ("a", "b", "c", "d20"))
    _grid_in_this_process_equals_worker_processes(out, tmp_path / "local")


def check_results(out: Path, run: subprocess.CompletedProcess, methods: tuple[str, ...], scenarios: tuple[str, ...]):
    """A finished tiny run in ``out`` (``scenarios``, ``methods`` besides the baselines) and its command's ``run``:
    results, units, figures, report and the command's output."""
    results = json.loads((out / "results.json").read_text())
    assert results["preset"] == "quick" and results["commit"]
    assert set(results["scenarios"]) == set(scenarios)
    for scenario, result in results["scenarios"].items():
        assert set(result["methods"]) == {*methods, "no_adapt", "oracle", "calibrated_ik"}
        # the engineer's reference needs no learning: 8 link scales fitted to 5 exact end positions give the
        # kinematics to well under a millimetre in the workspace (test_robots), so IK on them reaches within 5 mm
        assert result["methods"]["calibrated_ik"]["mean_cm"] < 0.5
        for method, res in result["methods"].items():
            assert np.isfinite(res["mean_cm"]) and res["mean_cm"] > 0
            assert len(res["per_robot"]) == 4  # one per platform
            units = out / "units" / scenario / method / "seed-0" / "eval.json"
            for label, robot in res["per_robot"].items():
                assert label[0] in "YKFB" and label[1:].isdigit()
                if units.exists():  # a meta-learner: the summary is the mean and t-interval of its 20 policies
                    per_policy = json.loads(units.read_text())["per_robot"][label]["per_policy_cm"]
                    assert len(per_policy) == (1 if method == "maml" else 20)
                    m, lo, hi = mean_ci95(per_policy)
                    assert robot["mean_cm"] == pytest.approx(m) and robot["ci95_cm"] == pytest.approx([lo, hi])
            if method == "maml":  # one solution: zero-width interval, no predictive region
                assert all(r["ci95_cm"][0] == r["ci95_cm"][1] for r in res["per_robot"].values())
                assert res["coverage90"] is None
            if method in ("ours", "versa", "avi"):  # 20 sampled policies: a share of goals, and the motion's shape
                assert 0 <= res["coverage90"] <= 1 and res["demo_cm"] > 0 and res["joint_rms_deg"] > 0
    figures = [f"scenario_{name}" for name in scenarios] + ["training_curves"]
    for name in figures + ["latents"] * ("ours" in methods):  # Fig. 7 is ours' task latents
        png = out / "figures" / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = (out / "report.md").read_text()
    assert "figures/scenario_a.png" in report and all(m in report for m in methods)
    assert "## Calibration of the uncertainty" in report and "smoke run" in report
    assert "run: " not in run.stdout  # progress goes to stderr, results to stdout
    assert "mean reaching error" in run.stdout


def _grid_in_this_process_equals_worker_processes(out: Path, local: Path):
    """Scenario (b) again, in this process, with ours and 2 training seeds, on a copy of the CLI run's data, VAE
    and sub-policy (the CLI ran its grid in worker processes, its default executor): every unit the two share
    gives the same results, bit for bit. (blr beside ours, whose units reuse ours' training, is the slow grid
    test's, test_ray.py, through Ray and worker processes against this process: here its compiled adaptation,
    calibration and end-noise programs alone were 36 s of compile CPU, measured with benchmarks/suite_compile.py.)"""
    from armfleet.cli.reproduce import Reproduce
    from armfleet.eval.reproduce import reproduce

    local.mkdir()
    for name in ("data", "vae", "policy"):
        shutil.copytree(out / name, local / name)
    marker = json.loads((out / "armfleet-output.json").read_text())
    (local / "armfleet-output.json").write_text(json.dumps({**marker, "complete": False}))
    cli = Reproduce(out=out, **TINY_OPTIONS).config()
    cfg = dataclasses.replace(cli, methods=("ours",), scenarios=("b",), seeds=2, ablation=())
    logs = []
    results = reproduce(local, cfg, preset="quick", log=logs.append)
    assert "dataset: done, skipped" in logs  # the copied stages were taken, not redone
    assert not [m for m in logs if m.startswith(("training the reference VAE", "training the sub-policy"))]
    for unit in ("b/ours/seed-0", "baselines", "calibrated_ik"):
        mine, theirs = (json.loads((d / "units" / unit / "eval.json").read_text()) for d in (local, out))
        assert mine == theirs, unit
    cli_b = json.loads((out / "results.json").read_text())["scenarios"]["b"]["methods"]
    for method in ("no_adapt", "oracle", "calibrated_ik"):
        assert results["scenarios"]["b"]["methods"][method] == cli_b[method], method
    assert (local / "models" / "b-ours" / "config.json").exists()
    assert len(results["scenarios"]["b"]["methods"]["ours"]["seeds"]["mean_cm"]) == 2


@pytest.mark.slow
def test_tiny_preset_runs_versa_and_avi_end_to_end(tmp_path):
    """VERSA and AVI through the whole tiny pipeline in all five scenarios (d10 besides the quick preset's),
    uninterrupted: their units, summaries (20 sampled policies each, coverage, the motion's shape), figures and
    report (the default suite's tiny run has ours and MAML in the quick preset's four)."""
    out = tmp_path / "run"
    scenarios = ("a", "b", "c", "d10", "d20")
    tiny = cli_options({**TINY_OPTIONS, "scenarios": ",".join(scenarios), "methods": "versa,avi"})
    run = subprocess.run([ARMFLEET, "reproduce", "--out", str(out), *tiny], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-2000:]
    check_results(out, run, ("versa", "avi"), scenarios)
