"""The picking run's outputs: results.json, report.md, the success figure, the camera-frame grid, a video of one
adapted pick and its replay file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from armfleet.eval.report import _plt, _save
from armfleet.io import atomic_write_text
from armfleet.picking.scene import IMAGE_SIZE, build_model, reset_home
from armfleet.picking.sim import MAX_TCP_SPEED
from armfleet.robots.sim import _mujoco, write_video

COLORS = {"ours": "tab:red", "maml": "tab:blue", "blr": "tab:brown", "versa": "tab:green", "avi": "tab:orange",
          "no_adaptation": "tab:gray", "scripted": "black"}
#: the adapted pick shown in the frames and the video: this method's first seed on this gripper
SHOWN = ("ours", 0.02)


def project(model, data, points, size=IMAGE_SIZE) -> np.ndarray:
    """Pixel (row, col) (N, 2) of world points (N, 3) in the fixed camera's image of ``size``."""
    pos, rot = data.cam_xpos[0], data.cam_xmat[0].reshape(3, 3)
    v = (np.asarray(points) - pos) @ rot  # camera frame: x right, y up, looking along -z
    f = 0.5 * size[0] / np.tan(np.deg2rad(model.cam_fovy[0]) / 2)
    return np.stack([0.5 * size[0] - f * v[:, 1] / -v[:, 2], 0.5 * size[1] + f * v[:, 0] / -v[:, 2]], axis=1)


def success_figure(results: dict, path: Path) -> None:
    plt = _plt()
    grippers = list(results["grippers"])
    methods = list(results["grippers"][grippers[0]])
    fig, ax = plt.subplots(figsize=(7, 3.2))
    width = 0.8 / len(methods)
    for k, m in enumerate(methods):
        rate = np.array([results["grippers"][g][m]["success"] for g in grippers]) * 100
        lo = np.array([results["grippers"][g][m]["wilson95"][0] for g in grippers]) * 100
        hi = np.array([results["grippers"][g][m]["wilson95"][1] for g in grippers]) * 100
        ax.bar(np.arange(len(grippers)) + (k - len(methods) / 2 + 0.5) * width, rate, width,
               yerr=[rate - lo, hi - rate], capsize=2, label=m.replace("_", " "), color=COLORS.get(m, "tab:purple"))
    ax.set_xticks(np.arange(len(grippers)), [f"gripper {g}" for g in grippers])
    ax.set_ylabel("picking success (%)")
    ax.set_ylim(0, 105)
    ax.set_title("5-shot adaptation to four gripper lengths (Wilson 95% intervals)")
    ax.legend(ncol=len(methods), fontsize=7, loc="lower left")
    _save(fig, path)


def _row(ev: dict, method: str, seed: int = 0) -> int:
    return next(i for i, r in enumerate(ev["rows"]) if r["method"] == method and r["seed"] == seed)


def frames_figure(data: dict, ev: dict, commands: np.ndarray, robot, path: Path, n: int = 8) -> None:
    """Camera frames of the first ``n`` evaluation scenes with the target's grasp point (white ring) and where
    the adapted policy's grasp went (cross: green picked, red missed)."""
    mujoco = _mujoco()
    plt = _plt()
    row = _row(ev, SHOWN[0])
    model = build_model(robot)  # the camera is fixed in the world: one model gives its pose for every scene
    d = mujoco.MjData(model)
    reset_home(model, d, robot)
    n = min(n, len(data["scenes"]["eval"]))
    cols = min(4, n)
    fig, axes = plt.subplots((n + cols - 1) // cols, cols, figsize=(3.2 * cols, 1.8 * ((n + cols - 1) // cols)),
                             squeeze=False)
    for e, ax in enumerate(axes.ravel()):
        ax.axis("off")
        if e >= n:
            continue
        scene = data["scenes"]["eval"][e]
        reached = robot.fk(commands[row, e, -1])
        px = project(model, d, np.stack([scene.grasp_point, reached]))
        ok = ev["rows"][row]["picks"][e]["success"]
        ax.imshow(data["images"]["eval"][e])
        ax.plot(px[0, 1], px[0, 0], "o", mfc="none", mec="white", ms=9, mew=1.5)
        ax.plot(px[1, 1], px[1, 0], "+", color="lime" if ok else "red", ms=11, mew=2)
        err = ev["rows"][row]["picks"][e]["grasp_error"] * 100
        ax.set_xlim(-0.5, IMAGE_SIZE[1] - 0.5)
        ax.set_ylim(IMAGE_SIZE[0] - 0.5, -0.5)
        ax.set_title(f"{'picked' if ok else 'missed'}, grasp {err:.1f} cm off", fontsize=8)
    fig.suptitle(f"{SHOWN[0]}, gripper {SHOWN[1] * 100:+.0f} cm: target grasp point (ring), policy's grasp (cross)",
                 fontsize=9, y=1.0)
    fig.tight_layout()
    _save(fig, path)


def pick_video(robot, scene, commands, lift, path: Path, *, overwrite: bool = True):
    """A GIF or MP4 (and PNG still) of one pick from a side view; returns its :class:`PickResult`."""
    from armfleet.picking.sim import PickSim

    mujoco = _mujoco()
    sim = PickSim(robot, scene)
    cam = mujoco.MjvCamera()
    cam.lookat[:] = [*scene.target.xy, 0.07]
    cam.distance, cam.azimuth, cam.elevation = 0.42, 160.0, -22.0
    frames: list = []
    result = sim.run(commands, lift, frames=frames, camera=cam, every=25)
    write_video(path, frames, fps=20, overwrite=overwrite)  # the still: the last frame, the end of the hold
    return result


def write_outputs(run, data, evals, results) -> None:
    from armfleet.picking.experiment import gripper_label
    from armfleet.picking.ik import lift_motion
    from armfleet.picking.robot import picking_robot

    out = run.out
    atomic_write_text(out / "results.json", json.dumps(results, indent=1) + "\n", overwrite=True)
    success_figure(results, out / "success.png")
    ev = next((e for e in evals if abs(e["gripper_m"] - SHOWN[1]) < 1e-9), evals[-1])
    if SHOWN[0] in {r["method"] for r in ev["rows"]}:
        with np.load(out / "eval" / f"gripper{ev['gripper_m'] * 100:+.0f}cm.npz") as f:
            commands = f["commands"]
        robot = picking_robot(ev["gripper_m"])
        frames_figure(data, ev, commands, robot, out / "frames.png")
        row = _row(ev, SHOWN[0])
        picks = ev["rows"][row]["picks"]
        e = next((i for i, p in enumerate(picks) if p["success"]), 0)  # the first scene the policy picks in
        lift = lift_motion(picking_robot(0.0), commands[row, e, -1:])[0]
        scene = data["scenes"]["eval"][e]
        pick_video(robot, scene, commands[row, e], lift, out / "pick.gif")
        atomic_write_text(out / "pick.json", json.dumps({
            "format": "armfleet-pick", "gripper_m": ev["gripper_m"], "scene": scene.to_dict(), "eval_scene": e,
            "commands": commands[row, e].tolist(), "lift": lift.tolist(), "method": SHOWN[0],
            "success": picks[e]["success"]}) + "\n", overwrite=True)
    write_report(out, results, gripper_label)


def _pct(r: dict) -> str:
    return f"{r['success'] * 100:.1f} [{r['wilson95'][0] * 100:.1f}, {r['wilson95'][1] * 100:.1f}]"


def write_report(out: Path, results: dict, gripper_label) -> None:
    cfg = results["config"]
    grippers = list(results["grippers"])
    methods = list(results["grippers"][grippers[0]])
    lines = [f"# Visuomotor picking (Sec. V-D), preset {results['preset']}", ""]
    if results["preset"] != "paper":
        lines += [f"**This is a {results['preset']} run: a smoke test of the pipeline at reduced size "
                  f"({cfg['fleet']} fleet robots, {cfg['train_scenes']} training images, {cfg['train']['epochs']} "
                  f"epochs, {cfg['seeds']} seed(s), {cfg['eval_scenes']} scenes per gripper). Its numbers say "
                  "nothing about the method; the paper preset's are in results/picking/.**", ""]
    lines += [
        f"Command: `{results.get('command')}`", "",
        "A YuMi (the official description's right arm and servo gripper, in MuJoCo with contacts and gravity) picks "
        "the red object among 2-4 distractors from one 92 x 184 camera image: the paper's CNN maps the image to an "
        "action latent, a robot-specific 938-parameter decoder maps it to 14 joint commands to a top-down grasp "
        "pose, then a fixed macro closes the gripper and lifts 10 cm. The meta-learners are trained on "
        f"{cfg['fleet']} simulated YuMis (link factors 0.9-1.1, gripper -2 to +3 cm) and adapted from 5 "
        f"demonstrations to the nominal YuMi with a gripper -1, 0, +1, +2 cm longer; {cfg['samples']} sampled "
        "policies, the one with the lowest support loss kept. "
        + ("Every training seed of a method is one meta-training. " if cfg["restarts"] == 1 else
           f"Every training seed of a method is the best of {cfg['restarts']} meta-training restarts by its final "
           "training loss (selection on the training robots only). ")
        + "Beyond the paper, meta-training adds a task-space term on the tool pose (the tool point and the last "
        f"joint's origin through the training robot's kinematics, weight {cfg['train']['end_weight']:g}; "
        f"{cfg['end_keypoints']} keypoint(s) of the last {cfg.get('end_steps', 1)} command(s)), "
        + (f"the meta-learner of {' and '.join(cfg['standardize_latents'])} sees the CNN's latents standardised by "
           "the fleet's training latents' mean and spread (the other methods and the no-adaptation decoder get "
           "them as they are), " if cfg.get("standardize_latents") else "")
        + "and the controller limits the tool point's speed between commands "
        f"to {MAX_TCP_SPEED:g} m/s. Success: the target lifted at least 4 cm and held "
        "by both fingers at the end; a gripper-table force above 15 N (the collision stop) fails the pick.",
        "",
        f"Success rate (%) over {cfg['eval_scenes']} random cluttered scenes per gripper, pooled over "
        f"{cfg['seeds']} training seed(s), with the Wilson 95% interval; per-seed rates below.", "",
        "| method | " + " | ".join(f"gripper {g}" for g in grippers) + " |",
        "| --- |" + " --- |" * len(grippers)]
    for m in methods:
        lines.append(f"| {m.replace('_', ' ')} | " + " | ".join(_pct(results["grippers"][g][m]) for g in grippers)
                     + " |")
    lines += ["", "Grasp-point error (cm, float64 FK of the last command against the target's grasp point) and "
              "per-seed success (%):", "",
              "| method | " + " | ".join(f"gripper {g}" for g in grippers) + " |",
              "| --- |" + " --- |" * len(grippers)]
    for m in methods:
        cells = []
        for g in grippers:
            r = results["grippers"][g][m]
            seeds = " / ".join(f"{s * 100:.1f}" for s in r["per_seed"])
            cells.append(f"{r['grasp_error_cm']:.2f} cm; {seeds}")
        lines.append(f"| {m.replace('_', ' ')} | " + " | ".join(cells) + " |")
    lines += ["", "Rows: *no adaptation* drives every gripper with the reference YuMi's own decoder (the VAE's); "
              "*scripted* executes the true robot's own motion to the true grasp point (ground-truth object pose and "
              "gripper length): the ceiling the simulator allows.", "",
              "![success](success.png)", "", "![frames](frames.png)", "",
              "One adapted pick (ours' first seed, gripper +2 cm, the first evaluation scene it picks in): `pick.gif`; "
              "replay it with "
              "`armfleet simulate --pick pick.json`.", ""]
    atomic_write_text(out / "report.md", "\n".join(lines) + "\n", overwrite=True)


__all__ = ["project", "success_figure", "frames_figure", "pick_video", "write_outputs", "write_report"]
