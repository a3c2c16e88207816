"""The README's shell blocks, run as written: "Your own robot" with the model that ships (default suite), the Quick
start's main job (slow: about 3 minutes)."""

import json
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import SHIPPED_MODEL

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def section_commands(title: str) -> list[str]:
    """The commands of the ```bash blocks of the README section ``title`` (continuation lines joined,
    comments dropped, `pip install` steps left out: the test runs in the installed environment)."""
    text = (ROOT / "README.md").read_text()
    body = text.split(f"## {title}\n", 1)[1].split("\n## ", 1)[0]
    commands = []
    for block in re.findall(r"```bash\n(.*?)```", body, re.S):
        for cmd in block.replace("\\\n", " ").splitlines():
            cmd = cmd.split("  #")[0].strip()
            if not cmd or cmd.startswith("#"):
                continue
            for part in cmd.split(" && "):
                if not part.startswith("pip install"):
                    commands.append(part)
    return commands


def run_in(cwd: Path, command: str) -> subprocess.CompletedProcess:
    argv = shlex.split(command)
    if argv[0] == "python":
        argv[0] = sys.executable
    elif argv[0] == "armfleet":
        argv[0] = str(BIN / "armfleet")
    return subprocess.run(argv, cwd=cwd, capture_output=True, text=True)


@SHIPPED_MODEL
def test_your_own_robot_runs_as_written(tmp_path):
    commands = section_commands("Your own robot")
    assert [shlex.split(c)[:2] for c in commands] == [
        ["python", "examples/make_demos.py"], ["armfleet", "robots"], ["armfleet", "adapt"], ["armfleet", "act"],
        ["armfleet", "simulate"]]
    shutil.copytree(ROOT / "examples", tmp_path / "examples")
    runs = [run_in(tmp_path, c) for c in commands]
    for command, run in zip(commands, runs):
        assert run.returncode == 0, (command, run.stderr[-2000:])
        assert "Traceback" not in run.stderr
    act = runs[3].stdout.splitlines()
    assert len(act) == 4 and all(re.match(r"goal \d: predicted end \[.*\], error \d+\.\d\d cm$", line) for line in act)
    assert "wrote 4 checked trajectories" in runs[3].stderr
    sim = [line for line in runs[4].stdout.splitlines() if line.startswith("trajectory")]
    assert len(sim) == 4
    video = next(shlex.split(commands[4])[i + 1] for i, a in enumerate(shlex.split(commands[4])) if a == "--video")
    assert (tmp_path / video).read_bytes()[:3] == b"GIF" and (tmp_path / video).with_suffix(".png").exists()


@pytest.mark.slow
def test_quick_start_main_job_runs_as_written(tmp_path):
    text = (ROOT / "README.md").read_text()
    block = re.search(r"## Quick start.*?```bash\n(.*?)```", text, re.S).group(1).strip()
    main_job = block.split(" && ", 1)[1]
    run = run_in(tmp_path, main_job)
    assert run.returncode == 0, run.stderr[-2000:]
    out = shlex.split(main_job)[shlex.split(main_job).index("--out") + 1]
    report = (tmp_path / out / "report.md").read_text()
    assert "This is a smoke run" in report and "mean reaching error" in run.stdout
    # its numbers mean something (issue 9): within a platform and across all four, ours adapted from 5
    # demonstrations misses by under half of what the unadapted decoder misses (measured 4.5 and 3.7 cm
    # against 17.4 on one seed); the left-out platform (c) is the hard case at this training length
    scenarios = json.loads((tmp_path / out / "results.json").read_text())["scenarios"]
    for scenario in ("a", "b"):
        got = scenarios[scenario]["methods"]
        assert {"ours", "maml", "no_adapt", "oracle"} <= set(got), scenario
        assert got["ours"]["mean_cm"] < 0.5 * got["no_adapt"]["mean_cm"], scenario


@pytest.mark.slow
def test_picking_section_runs_as_written(tmp_path):
    """The picking section's quick run and replay, as written (the paper command is the committed results')."""
    commands = [c for c in section_commands("Results: visuomotor picking (Sec. V-D)") if "--preset paper" not in c]
    assert [shlex.split(c)[:2] for c in commands] == [["armfleet", "reproduce"], ["armfleet", "simulate"]]
    runs = [run_in(tmp_path, c) for c in commands]
    for command, run in zip(commands, runs):
        assert run.returncode == 0, (command, run.stderr[-2000:])
    assert "picking success" in runs[0].stdout and re.match(r"(picked|missed): target lifted", runs[1].stdout)
