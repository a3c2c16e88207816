"""The shared CLI-trained model of the tests (``tests/conftest.py``'s ``trained_model``: 20 YuMi and 20 Panda
variants x 100 targets, VAE, EM sub-policy, ours at 1000 epochs, meta-batch 8, the paper's loss) trained again on
other seeds, and ``tests/test_adapt.py::test_end_to_end_adapt_and_act``'s measurement on each: the mean reach (by
pinocchio) of 20 goals on the modified Panda (links 8% longer / 5% shorter, joint 7's axis tilted by 0.1 rad)
after adapting to 5 demonstrations, the adapted policy's own commands (``act --no-refine``: act's end refinement
reaches every goal to 0.00 cm whatever the policy), and no adaptation's. The test's thresholds (6 cm, a third of no
adaptation's) are meant to hold for every training: this prints what the trainings reach.

Usage: python benchmarks/adapt_seeds.py --out DIR [--runs 0:0,0:1,0:2,1:0,2:0] [--epochs 1000]
       (--runs: data seed:meta-training seed, ...)
"""

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

# the tests' helpers, imported with their conftest, which sets the test session's XLA settings where none are set:
# these are the CLI's own (its user cache, every core), so the commands run as a user's do
os.environ.setdefault("XLA_FLAGS", "")
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
                                                       / "armfleet" / "xla"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import conftest  # noqa: E402
from test_adapt import PANDA_HOME, PinArm, modified_panda_urdf, my_goals, no_adaptation_ends  # noqa: E402

os.rmdir(conftest._OWN_CACHE)  # the session cache conftest made, unused here

import numpy as np  # noqa: E402

ARMFLEET = str(Path(sys.executable).with_name("armfleet"))


def cli(*args) -> None:
    run = subprocess.run([ARMFLEET, *map(str, args)], capture_output=True, text=True)
    if run.returncode:
        raise SystemExit(f"armfleet {' '.join(map(str, args[:1]))} failed: {run.stderr[-1500:]}")


def train(d: Path, data_seed: int, seed: int, epochs: int) -> None:
    """The fixture's four commands, with the dataset's and the meta-training's seeds (and its epochs)."""
    cli("generate", "--out", d / "data", "--platforms", "yumi,panda", "--per-platform", "20", "--targets", "100",
        "--seed", data_seed)
    cli("train-vae", "--data", d / "data", "--out", d / "vae")
    cli("train-policy", "--data", d / "data", "--vae", d / "vae", "--out", d / "policy")
    cli("meta-train", "--method", "ours", "--data", d / "data", "--vae", d / "vae", "--policy", d / "policy",
        "--out", d / "ours", "--epochs", epochs, "--meta-batch", "8", "--learning-rate", "1e-3", "--end-weight", "0",
        "--seed", seed)


def measure(model_dir: Path, robot_dir: Path, work: Path) -> tuple[float, float]:
    """The test's adapted and unadapted mean reach (m), its goals drawn as it draws them (rng seed 0)."""
    rng = np.random.default_rng(0)
    arm = PinArm(robot_dir / "my_panda.urdf")
    demo_goals = my_goals(rng, 5)
    demos = np.stack([conftest.min_jerk_demo(PANDA_HOME, arm.ik(g, PANDA_HOME)) for g in demo_goals])
    np.savez(work / "demos.npz", joints=demos, end_positions=np.stack([arm.fk(d[-1]) for d in demos]))
    cli("adapt", "--model", model_dir, "--robot", robot_dir / "robot.json", "--demos", work / "demos.npz",
        "--out", work / "adapted")
    goals = my_goals(rng, 20)
    np.savetxt(work / "goals.csv", goals, delimiter=",")
    cli("act", "--policy", work / "adapted", "--goals", work / "goals.csv", "--out", work / "traj.npz",
        "--max-error-cm", "50", "--no-refine")
    with np.load(work / "traj.npz") as npz:
        reached = np.stack([arm.fk(q[-1]) for q in npz["joints"]])
    no_adapt = no_adaptation_ends(model_dir, robot_dir / "robot.json", arm, goals)
    return (float(np.linalg.norm(reached - goals, axis=-1).mean()),
            float(np.linalg.norm(no_adapt - goals, axis=-1).mean()))


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", type=Path, required=True, help="a new directory for the trainings")
    parser.add_argument("--runs", default="0:0,0:1,0:2,1:0,2:0", help="data seed:meta-training seed, ...")
    parser.add_argument("--epochs", type=int, default=1000, help="meta-training epochs (the fixture's: 1000)")
    args = parser.parse_args()
    args.out.mkdir(parents=True)
    robot_dir = args.out / "robot"
    robot_dir.mkdir()
    modified_panda_urdf(robot_dir / "my_panda.urdf")
    cli("robots", "import", robot_dir / "my_panda.urdf", "--base-link", "panda_link0", "--tip-link", "tool",
        "--home", *map(str, PANDA_HOME), "--out", robot_dir / "robot.json")
    errors = []
    for run in args.runs.split(","):
        data_seed, seed = map(int, run.split(":"))
        d = args.out / f"data{data_seed}-seed{seed}"
        d.mkdir()
        start = time.perf_counter()
        train(d, data_seed, seed, args.epochs)
        adapted, none = measure(d / "ours", robot_dir, d)
        errors.append(adapted)
        print(f"data seed {data_seed}, meta-training seed {seed}: adapted {100 * adapted:.2f} cm, no adaptation "
              f"{100 * none:.2f} cm ({adapted / none:.3f} of it); {time.perf_counter() - start:.0f} s", flush=True)
    print(f"worst {100 * max(errors):.2f} cm, mean {100 * np.mean(errors):.2f} cm over {len(errors)} trainings "
          "(the test's bar: 6 cm and a third of no adaptation's)")


if __name__ == "__main__":
    main()
