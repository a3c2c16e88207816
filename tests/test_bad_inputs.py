"""Every bad input of the reliability report ends in one `error:` line naming the problem, exit status 2, no
traceback, and no file created, changed or deleted.

The cases run through ``armfleet.cli.main`` in this process (``conftest.cli_in_process``), the function the
installed script calls (an uncaught exception would fail the test, so "no traceback" is checked by construction);
the script's own refusals are checked by test_cli_help.py (a missing required option) and by the no-OpenGL case
below.
"""

import json
import shutil
import stat
from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import load as st_load
from conftest import cli_in_process
from safetensors.numpy import save as st_save

from armfleet.data.trajectories import ros_duration
from armfleet.robots import load


def tree(root: Path) -> dict:
    out = {}
    for p in sorted(root.rglob("*")):
        st = p.lstat()
        out[str(p)] = (stat.S_IFMT(st.st_mode), st.st_size, st.st_mtime_ns,
                       p.read_bytes() if p.is_file() and st.st_size < 10**7 else None)
    return out


def panda_urdf(**edits) -> str:
    """The nominal Panda chain as a small URDF, with text edits applied."""
    r = load("panda")
    lines = ['<robot name="p">', '<link name="base"/>']
    parent = "base"
    for i in range(7):
        lines += [f'<link name="l{i + 1}"/>', f'<joint name="j{i + 1}" type="revolute"><parent link="{parent}"/>'
                  f'<child link="l{i + 1}"/><origin xyz="{" ".join(map(str, r.origin_xyz[i]))}" '
                  f'rpy="{" ".join(map(str, r.origin_rpy[i]))}"/><axis xyz="0 0 1"/>'
                  f'<limit lower="{r.lower[i]}" upper="{r.upper[i]}" effort="1" velocity="{r.velocity[i]}"/></joint>']
        parent = f"l{i + 1}"
    text = "\n".join(lines + ["</robot>"])
    for old, new in edits.items():
        assert old in text
        text = text.replace(old, new, 1)
    return text


def robot_json(**changes) -> str:
    d = load("panda").to_dict()
    d.update(changes)
    return json.dumps(d)


def edit_config(adapted: Path, dest: Path, change) -> Path:
    shutil.copytree(adapted, dest)
    meta = json.loads((dest / "config.json").read_text())
    change(meta)
    (dest / "config.json").write_text(json.dumps(meta))
    return dest


def flip_tensor_bit(adapted: Path, dest: Path) -> Path:
    shutil.copytree(adapted, dest)
    data = bytearray((dest / "params.safetensors").read_bytes())
    data[-100] ^= 0x40  # a bit inside the last tensor's data, past the header
    (dest / "params.safetensors").write_bytes(bytes(data))
    return dest


def nan_weight(adapted: Path, dest: Path) -> Path:
    """A NaN weight whose digest was recomputed: only the finiteness check can catch it."""
    import hashlib

    shutil.copytree(adapted, dest)
    tensors = dict(st_load((dest / "params.safetensors").read_bytes()))
    name = sorted(tensors)[0]
    t = tensors[name].copy()
    t.reshape(-1)[0] = np.nan
    tensors[name] = t
    (dest / "params.safetensors").write_bytes(st_save(tensors))
    meta = json.loads((dest / "config.json").read_text())
    meta["sha256"][name] = hashlib.sha256(t.tobytes()).hexdigest()
    (dest / "config.json").write_text(json.dumps(meta))
    return dest


def _method(meta, key, value):
    meta["config"]["method"][key] = value


# name -> (setup(tmp, fx) -> argv, needle in the error line). fx: the session fixtures' directories.
CASES = {
    # ---- act: durations, goals, accuracy
    "act duration nan npz": (lambda t, fx: ["act", "--policy", fx.adapted, "--goals", "0.45,0,0.25", "--out",
                                            t / "t.npz", "--duration", "nan"], "--duration nan"),
    "act duration nan json": (lambda t, fx: ["act", "--policy", fx.adapted, "--goals", "0.45,0,0.25", "--out",
                                             t / "t.json", "--duration", "nan"], "--duration nan"),
    "act duration inf json": (lambda t, fx: ["act", "--policy", fx.adapted, "--goals", "0.45,0,0.25", "--out",
                                             t / "t.json", "--duration", "inf"], "--duration inf"),
    "act duration inf csv": (lambda t, fx: ["act", "--policy", fx.adapted, "--goals", "0.45,0,0.25", "--out",
                                            t / "t.csv", "--duration", "inf"], "--duration inf"),
    "act duration 0": (lambda t, fx: ["act", "--policy", fx.adapted, "--goals", "0.45,0,0.25", "--out",
                                      t / "t.csv", "--duration", "0"], "--duration 0"),
    "act duration 1 s too fast": (lambda t, fx: ["act", "--policy", fx.adapted, "--goals", "0.52,0.1,0.2;0.4,0,0.2",
                                                 "--out", t / "t.npz", "--duration", "0.05"], "2 of 2 goals refused"),
    "act goal 10 m away": (lambda t, fx: ["act", "--policy", fx.adapted, "--goals", "10,0,0.3", "--out",
                                          t / "t.npz"], "1 of 1 goals refused"),
    "act goal 1e308": (lambda t, fx: ["act", "--policy", fx.adapted, "--goals", "1e308,0,0", "--out", t / "t.npz"],
                       "1 of 1 goals refused"),
    "act clipped far goal": (lambda t, fx: ["act", "--policy", fx.adapted, "--goals", "0.45,0,-0.6", "--clip",
                                            "--out", t / "t.npz"], "1 of 1 goals refused"),
    "act some goals refused": (lambda t, fx: ["act", "--policy", fx.adapted, "--goals", "0.45,0,0.25;3,0,0",
                                              "--out", t / "t.npz"], "pass --partial to write the 1 accepted"),
    "act max error nan": (lambda t, fx: ["act", "--policy", fx.adapted, "--goals", "0.45,0,0.25", "--out",
                                         t / "t.npz", "--max-error-cm", "nan"], "--max-error-cm nan"),
    "act unknown format": (lambda t, fx: ["act", "--policy", fx.adapted, "--goals", "0.45,0,0.25", "--out",
                                          t / "t.txt"], "unknown output format"),
    "act empty npy goals": (lambda t, fx: [(t / "g.npy").write_bytes(b""), "act", "--policy", fx.adapted, "--goals",
                                           t / "g.npy", "--out", t / "t.npz"][1:], "cannot read goals"),
    "act goals json dict": (lambda t, fx: [(t / "g.json").write_text('{"x": 1}'), "act", "--policy", fx.adapted,
                                           "--goals", t / "g.json", "--out", t / "t.npz"][1:], "expected a list"),
    "act goals missing file": (lambda t, fx: ["act", "--policy", fx.adapted, "--goals", t / "nope.csv", "--out",
                                              t / "t.npz"], "does not exist"),
    "act policy a plain directory": (lambda t, fx: [(t / "mine").mkdir(), "act", "--policy", t / "mine", "--goals",
                                                    "0.45,0,0.25", "--out", t / "t.npz"][1:],
                                     "holds no armfleet adapted policy (no config.json in it): pass the --out "
                                     "directory of `armfleet adapt`"),
    "act policy a meta-model": (lambda t, fx: ["act", "--policy", fx.model, "--goals", "0.45,0,0.25", "--out",
                                               t / "t.npz"],
                                "holds a 'meta' checkpoint, expected 'adapted': pass the --out directory of `armfleet "
                                "adapt`"),
    "adapt model a plain directory": (lambda t, fx: [(t / "mine").mkdir(), "adapt", "--model", t / "mine", "--robot",
                                                     fx.robot, "--demos", fx.demos, "--out", t / "a"][1:],
                                      "holds no armfleet meta-model"),
    "act out is an existing file": (lambda t, fx: [(t / "t.npz").write_bytes(b"mine"), "act", "--policy", fx.adapted,
                                                   "--goals", "0.45,0,0.25", "--out", t / "t.npz"][1:],
                                    "pass --overwrite"),
    "act out unwritable": (lambda t, fx: ["act", "--policy", fx.adapted, "--goals", "0.45,0,0.25", "--out",
                                          "/proc/armfleet-test/t.npz"], "cannot"),
    # ---- corrupt or hand-edited checkpoints
    "checkpoint bit flip": (lambda t, fx: ["act", "--policy", flip_tensor_bit(fx.adapted, t / "a"), "--goals",
                                           "0.45,0,0.25", "--out", t / "t.npz"], "does not match its stored digest"),
    "checkpoint NaN weight": (lambda t, fx: ["act", "--policy", nan_weight(fx.adapted, t / "a"), "--goals",
                                             "0.45,0,0.25", "--out", t / "t.npz"], "holds NaN or inf"),
    "checkpoint unknown key": (lambda t, fx: ["act", "--policy", edit_config(
        fx.adapted, t / "a", lambda m: _method(m, "colour", "red")), "--goals", "0.45,0,0.25", "--out",
        t / "t.npz"], "unknown keys ['colour']"),
    "checkpoint missing n_states": (lambda t, fx: ["act", "--policy", edit_config(
        fx.adapted, t / "a", lambda m: m["config"].pop("n_states")), "--goals", "0.45,0,0.25", "--out",
        t / "t.npz"], "n_states = None"),
    "checkpoint text n_states": (lambda t, fx: ["act", "--policy", edit_config(
        fx.adapted, t / "a", lambda m: m["config"].update(n_states="two")), "--goals", "0.45,0,0.25", "--out",
        t / "t.npz"], "n_states = 'two'"),
    "checkpoint missing config": (lambda t, fx: ["act", "--policy", edit_config(
        fx.adapted, t / "a", lambda m: m.pop("config")), "--goals", "0.45,0,0.25", "--out", t / "t.npz"],
        "no config object"),
    "checkpoint text encoder": (lambda t, fx: ["act", "--policy", edit_config(
        fx.adapted, t / "a", lambda m: _method(m, "encoder", "big")), "--goals", "0.45,0,0.25", "--out",
        t / "t.npz"], "encoder = 'big'"),
    "checkpoint text box": (lambda t, fx: ["act", "--policy", edit_config(
        fx.adapted, t / "a", lambda m: m["config"].update(box=["here", "there"])), "--goals", "0.45,0,0.25",
        "--out", t / "t.npz"], "workspace box"),
    # ---- robot descriptions
    "robot zero axis": (lambda t, fx: [(t / "r.json").write_text(robot_json(axes=[[0, 0, 0]] + [[0, 0, 1]] * 6)),
                                       "adapt", "--model", fx.model, "--robot", t / "r.json", "--demos", fx.demos,
                                       "--out", t / "out"][1:], "zero axis"),
    "robot link_radius text": (lambda t, fx: [(t / "r.json").write_text(robot_json(link_radius="big")), "adapt",
                                              "--model", fx.model, "--robot", t / "r.json", "--demos", fx.demos,
                                              "--out", t / "out"][1:], "link_radius"),
    "robot joint_names number": (lambda t, fx: [(t / "r.json").write_text(robot_json(joint_names=5)), "adapt",
                                                "--model", fx.model, "--robot", t / "r.json", "--demos", fx.demos,
                                                "--out", t / "out"][1:], "joint_names"),
    "robot a URDF": (lambda t, fx: [(t / "p.urdf").write_text(panda_urdf()), "adapt", "--model", fx.model,
                                    "--robot", t / "p.urdf", "--demos", fx.demos, "--out", t / "out"][1:],
                     "is a URDF, not a robot description: import it first with `armfleet robots import"),
    "robot json of something else": (lambda t, fx: [(t / "r.json").write_text('{"name": "x"}'), "adapt", "--model",
                                                    fx.model, "--robot", t / "r.json", "--demos", fx.demos, "--out",
                                                    t / "out"][1:],
                                     "is not an armfleet robot file (no format_version)"),
    # ---- URDFs
    "urdf lower abc": (lambda t, fx: [(t / "p.urdf").write_text(panda_urdf(**{'lower="': 'lower="abc'})), "robots",
                                      "import", t / "p.urdf", "--base-link", "base", "--tip-link", "l7", "--out",
                                      t / "r.json"][1:], "is not a number"),
    "urdf joint without parent": (lambda t, fx: [(t / "p.urdf").write_text(panda_urdf(
        **{'<parent link="l3"/>': ''})), "robots", "import", t / "p.urdf", "--base-link", "base", "--tip-link", "l7",
        "--out", t / "r.json"][1:], "has no <parent"),
    "urdf kinematic loop": (lambda t, fx: [(t / "p.urdf").write_text(panda_urdf(
        **{'<parent link="base"/>': '<parent link="l5"/>'})), "robots", "import", t / "p.urdf", "--base-link", "base",
        "--tip-link", "l7", "--out", t / "r.json"][1:], "form a loop"),
    "import out existing": (lambda t, fx: [(t / "p.urdf").write_text(panda_urdf()), (t / "r.json").write_text("x"),
                                           "robots", "import", t / "p.urdf", "--base-link", "base", "--tip-link",
                                           "l7", "--out", t / "r.json"][2:], "pass --overwrite"),
    # ---- demonstrations
    "demos empty npz": (lambda t, fx: [(t / "d.npz").write_bytes(b""), "adapt", "--model", fx.model, "--robot",
                                       fx.robot, "--demos", t / "d.npz", "--out", t / "out"][1:],
                        "cannot read demonstrations"),
    "demos strings": (lambda t, fx: [np.savez(t / "d.npz", joints=np.array([["a"] * 7] * 14)), "adapt", "--model",
                                     fx.model, "--robot", fx.robot, "--demos", t / "d.npz", "--out", t / "out"][1:],
                      "not a numeric array"),
    "demos json list": (lambda t, fx: [(t / "d.json").write_text("[1, 2, 3]"), "adapt", "--model", fx.model,
                                       "--robot", fx.robot, "--demos", t / "d.json", "--out", t / "out"][1:],
                        "not an object with 'joints'"),
    "demos csv extra column": (lambda t, fx: [(t / "d.csv").write_text(
        "demo,step,q1,q2,q3,q4,q5,q6,q7\n0,0,0,0,0,-2.2,0,1.6,0.8,99\n"), "adapt", "--model", fx.model, "--robot",
        fx.robot, "--demos", t / "d.csv", "--out", t / "out"][1:], "more values than the header"),
    "adapt out is a user directory": (lambda t, fx: [(t / "mine").mkdir(), (t / "mine" / "thesis.txt").write_text(
        "x"), "adapt", "--model", fx.model, "--robot", fx.robot, "--demos", fx.demos, "--out", t / "mine"][2:],
        "not an armfleet output"),
    "adapt out is an earlier adaptation": (lambda t, fx: ["adapt", "--model", fx.model, "--robot", fx.robot,
                                                          "--demos", fx.demos, "--out", fx.adapted],
                                           "pass --overwrite"),
    # ---- training options
    "meta-train lr nan": (lambda t, fx: ["meta-train", "--method", "ours", "--data", fx.data, "--vae", fx.vae,
                                         "--out", t / "m", "--learning-rate", "nan"], "--learning-rate nan"),
    "meta-train lr inf": (lambda t, fx: ["meta-train", "--method", "ours", "--data", fx.data, "--vae", fx.vae,
                                         "--out", t / "m", "--learning-rate", "inf"], "--learning-rate inf"),
    "meta-train policy nope": (lambda t, fx: ["meta-train", "--method", "ours", "--data", fx.data, "--vae", fx.vae,
                                              "--policy", t / "nope", "--out", t / "m"], "does not exist"),
    "meta-train robots unknown": (lambda t, fx: ["meta-train", "--method", "ours", "--data", fx.data, "--vae",
                                                 fx.vae, "--out", t / "m", "--train-robots", "kuka"],
                                  "'kuka' is neither"),
    "train-vae reference targets -1": (lambda t, fx: ["train-vae", "--data", fx.data, "--out", t / "v",
                                                      "--reference-targets", "-1"], "--reference-targets -1"),
    "train-policy iterations 0": (lambda t, fx: ["train-policy", "--data", fx.data, "--vae", fx.vae, "--out",
                                                 t / "p", "--iterations", "0"], "iterations must be"),
    "train-policy iterations -1": (lambda t, fx: ["train-policy", "--data", fx.data, "--vae", fx.vae, "--out",
                                                  t / "p", "--iterations", "-1"], "iterations must be"),
    "generate duplicate platforms": (lambda t, fx: ["generate", "--out", t / "d", "--platforms", "panda,panda"],
                                     "name one twice"),
    "generate per-platform 0": (lambda t, fx: ["generate", "--out", t / "d", "--per-platform", "0"],
                                "--per-platform 0"),
    "reproduce per-platform 0": (lambda t, fx: ["reproduce", "--out", t / "r", "--per-platform", "0"],
                                 "--per-platform 0"),
    "reproduce per-platform too few": (lambda t, fx: ["reproduce", "--out", t / "r", "--per-platform", "10"],
                                       "too few training robots"),
    # ---- simulate
    "simulate unknown video": (lambda t, fx: ["simulate", "--robot", fx.robot, "--trajectory", t / "x.npz",
                                              "--video", t / "v.avi"], "unknown video format"),
    "simulate missing trajectory": (lambda t, fx: ["simulate", "--robot", fx.robot, "--trajectory", t / "x.npz"],
                                    "cannot read trajectories"),
    "simulate without robot": (lambda t, fx: ["simulate", "--trajectory", t / "x.npz"],
                               "simulate needs --robot FILE and --trajectory FILE"),
    "simulate pick and robot": (lambda t, fx: ["simulate", "--pick", t / "p.json", "--robot", fx.robot],
                                "leave out --robot and --trajectory"),
    "simulate missing pick file": (lambda t, fx: ["simulate", "--pick", t / "p.json"], "p.json"),
    "simulate pick of another format": (lambda t, fx: (t / "p.json").write_text('{"format": "x"}') and
                                        ["simulate", "--pick", t / "p.json"], "is not a pick file"),
    # ---- reproduce --experiment picking
    "picking with a reaching option": (lambda t, fx: ["reproduce", "--experiment", "picking", "--epochs", "3",
                                                      "--out", t / "p"], "--epochs is an option of the reaching"),
    "picking unknown method": (lambda t, fx: ["reproduce", "--experiment", "picking", "--methods", "nope",
                                              "--out", t / "p"], "unknown method 'nope'"),
    "reaching tiny preset": (lambda t, fx: ["reproduce", "--preset", "tiny", "--out", t / "r"],
                             "--preset tiny exists for --experiment picking only"),
}


class Fixtures:
    def __init__(self, model_dir: Path, panda_dir: Path):
        self.model, self.data, self.vae = model_dir / "ours", model_dir / "data", model_dir / "vae"
        self.adapted, self.robot, self.demos = panda_dir / "adapted", panda_dir / "robot.json", panda_dir / "demos.npz"


@pytest.fixture(scope="module")
def fx(trained_model, panda_adapted):
    return Fixtures(trained_model, panda_adapted)


@pytest.mark.parametrize("case", list(CASES))
def test_bad_input(case, fx, tmp_path, monkeypatch):
    setup, needle = CASES[case]
    monkeypatch.chdir(tmp_path)
    argv = [str(a) for a in setup(tmp_path, fx)]
    watched = [tmp_path, fx.model.parent, fx.adapted.parent]
    before = [tree(w) for w in watched]
    run = cli_in_process(*argv)
    code, err = run.returncode, run.stderr
    errors = [line for line in err.splitlines() if line.startswith("error:")]
    assert code == 2, err[-2000:]
    assert len(errors) == 1 and err.strip().splitlines()[-1] == errors[0], err[-2000:]
    assert needle in errors[0], errors[0]
    assert [tree(w) for w in watched] == before, "a bad input changed files on disk"


def test_ros_durations_are_valid():
    """time_from_start of ROS: nanosec in [0, 1e9) (22.4 s once came out as 7 s + 1e9 ns)."""
    assert ros_duration(22.4) == {"sec": 22, "nanosec": 400_000_000}
    assert ros_duration(7.9999999999) == {"sec": 8, "nanosec": 0}
    for t in np.linspace(0, 30, 1001):
        d = ros_duration(t)
        assert 0 <= d["nanosec"] < 10**9 and abs(d["sec"] + d["nanosec"] * 1e-9 - t) < 1e-9


def test_a_quote_in_the_robot_name_is_data_not_xml(tmp_path):
    from armfleet.robots.sim import simulate

    robot = load("panda").replace(name='my "panda" <arm> & co')
    finals, worst = simulate(robot, np.linspace(robot.home, robot.home + 0.1, 14)[None], duration=1.0)
    np.testing.assert_allclose(finals[0], robot.fk(robot.home + 0.1), atol=5e-3)
    robot.to_urdf(tmp_path / "r.urdf")
    import xml.etree.ElementTree as ET

    assert ET.parse(tmp_path / "r.urdf").getroot().get("name") == robot.name


def test_no_opengl_backend_is_one_clear_line(panda_adapted, tmp_path):
    """Without a working OpenGL backend MuJoCo fails on import; simulate names the missing libraries."""
    import os
    import subprocess

    from conftest import ARMFLEET

    np.savez(tmp_path / "t.npz", joints=np.linspace(load("panda").home, load("panda").home + 0.1, 14)[None])
    run = subprocess.run([ARMFLEET, "simulate", "--robot", panda_adapted / "robot.json", "--trajectory",
                          tmp_path / "t.npz", "--video", tmp_path / "v.gif"], capture_output=True, text=True,
                         env={**os.environ, "MUJOCO_GL": "no-such-backend"})
    assert run.returncode == 2 and "Traceback" not in run.stderr
    assert run.stderr.strip().splitlines()[-1].startswith("error: MuJoCo could not load its OpenGL backend")
    assert "libegl1" in run.stderr and not (tmp_path / "v.gif").exists()
