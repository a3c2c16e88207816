"""What bounds the picking policy: the paper's 938-parameter decoder fitted to the reference YuMi's own motions
(the oracle: all 3,000 training motions, 20,000 Adam steps, early stopping on a held-out fifth) from different
latents and losses, each driving the reference gripper in the run's evaluation scenes (MuJoCo, as the run's
evaluation). Reads a finished `armfleet reproduce --experiment picking` run directory (its scenes, images, VAE
and CNN); trains nothing of the run.

Rows: the VAE decoder on the CNN's latents (the run's no-adaptation policy on the +0 cm gripper); the oracle on
the CNN's latents with the trajectory loss alone, with the tool-point term (weight 1) and with the tool-pose term
(the last joint's origin and the tool point, weight 3) at the last command and over the last 5 (the picking
meta-training's setting, ``end_steps`` 5); the oracle on ideal
latents (the VAE encoder's means of the true motions to each scene: perfect perception); the scripted motion.

Usage: python benchmarks/picking_bounds.py --run DIR [--scenes 200]
"""

import argparse
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from armfleet.meta.baselines import OracleConfig, train_oracle
from armfleet.meta.methods import EndTarget, end_keypoints
from armfleet.models.decoder import decode
from armfleet.models.normalize import normalize, scales
from armfleet.models.vae import encode
from armfleet.picking.experiment import open_run, pick_all
from armfleet.picking.ik import grasp_motion
from armfleet.picking.robot import picking_robot
from armfleet.robots.kinematics import chain_frames
from armfleet.rollout import executed_commands


def measure(robot, scenes, commands) -> dict:
    """Success, collisions, grasp-point error and tool tilt of commands (E, 14, 7) of the reference ``robot`` in
    ``scenes``."""
    grasps = np.array([s.grasp_point for s in scenes])
    frames = chain_frames(robot.kin_params(), commands[:, -1], np)
    miss = frames.points[:, -1] - grasps
    tilt = np.degrees(np.arccos(np.clip(-frames.tip_rot[:, 2, 2], -1, 1)))
    picks = pick_all(0.0, scenes, commands[None])[0]  # the run's evaluation physics (nominal controller)
    return {"success": np.mean([p["success"] for p in picks]), "collisions": np.mean([p["collision"] for p in picks]),
            "xy_cm": 100 * np.linalg.norm(miss[:, :2], axis=1).mean(), "z_sd_cm": 100 * miss[:, 2].std(),
            "tilt_deg": tilt.mean()}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--run", type=Path, required=True)
    parser.add_argument("--scenes", type=int, default=200)
    args = parser.parse_args()
    _, data, vae, _, latents = open_run(args.run)
    robot = picking_robot(0.0)
    scenes = data["scenes"]["eval"][:args.scenes]
    ok = data["ref_ok"]
    tau = normalize(robot, data["ref_q"])
    home, half = scales(robot)
    scripted, scripted_ok = grasp_motion(robot, np.array([s.grasp_point for s in scenes]))
    ideal_eval = np.asarray(encode(vae, jnp.asarray(normalize(robot, scripted), jnp.float32))[0])
    ideal_train = np.asarray(encode(vae, jnp.asarray(tau, jnp.float32))[0])
    kin = robot.kin_params(np.float32)
    tool = EndTarget(kin, home, half, robot.fk(data["ref_q"][:, -1]))
    pose = EndTarget(kin, home, half, end_keypoints(robot, data["ref_q"][:, -1]))
    path = EndTarget(kin, home, half, end_keypoints(robot, data["ref_q"][:, -5:]))  # (N, 5, 2, 3)

    def oracle(alpha_train, alpha_eval, end=None, weight=0.0):
        phi = train_oracle(alpha_train, tau, ok.astype(np.float32), key=jax.random.PRNGKey(0),
                           cfg=OracleConfig(steps=20000, end_weight=weight), end=end)
        return np.asarray(decode(phi, jnp.asarray(alpha_eval[:args.scenes], jnp.float32)), np.float64)

    rows = {
        "VAE decoder on the CNN's latents (no adaptation)":
            np.asarray(decode(vae["decoder"], jnp.asarray(latents["eval"][:args.scenes])), np.float64),
        "oracle, CNN latents, trajectory loss": oracle(latents["train"], latents["eval"]),
        "oracle, CNN latents, + tool-point term (1)": oracle(latents["train"], latents["eval"], tool, 1.0),
        "oracle, CNN latents, + tool-pose term (3)": oracle(latents["train"], latents["eval"], pose, 3.0),
        "oracle, CNN latents, + tool-pose term, last 5 (3)": oracle(latents["train"], latents["eval"], path, 3.0),
        "oracle, ideal latents, trajectory loss": oracle(ideal_train, ideal_eval),
    }
    print(f"reference gripper, {len(scenes)} evaluation scenes of {args.run}")
    print(f"{'policy':52s} success collisions  xy (cm)  z sd (cm)  tilt (deg)")
    for name, tau_eval in rows.items():
        m = measure(robot, scenes, executed_commands(robot, tau_eval))
        print(f"{name:52s} {100 * m['success']:6.1f}% {100 * m['collisions']:9.1f}% {m['xy_cm']:8.2f} "
              f"{m['z_sd_cm']:10.2f} {m['tilt_deg']:11.1f}", flush=True)
    m = measure(robot, [s for s, v in zip(scenes, scripted_ok) if v], scripted[scripted_ok])
    print(f"{'scripted (the true motion)':52s} {100 * m['success']:6.1f}% {100 * m['collisions']:9.1f}%")


if __name__ == "__main__":
    main()
