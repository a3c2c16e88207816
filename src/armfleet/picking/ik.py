"""Top-down grasp inverse kinematics and the reference picking motion, batched in JAX.

The task of a grasp pose is the tool point at a target and the tool's z axis pointing down (the fingers
vertical); the rotation about the vertical is free. One damped-least-squares iteration on the 6-D error

    e = [x* - p(q);  z(q) x (0, 0, -1)]        J = [J_p; J_w]   (J_w: the joint axes in the world)
    dq = J^T (J J^T + lambda^2 I)^-1 (e - J k (q_home - q)) + k (q_home - q),   q <- clip(q + dq, lower, upper)

(the orientation row uses the full angular Jacobian, so the free rotation is settled by the null-space pull to
home, which keeps postures of one target alike over the fleet: consistent trajectories).

The reference motion to a grasp point g (``grasp_motion``), 14 commands as every armfleet trajectory: 10
min-jerk steps in joint space from home to the pre-grasp pose ``APPROACH`` m above g, then 4 steps straight down
(pose IK at 3/4, 1/2, 1/4 and 0 of the approach height, each started from the previous one).

Consistent motions (the paper's condition for a smooth latent space): every pre-grasp IK starts from the robot's
own pre-grasp posture at the picking area's centre (:func:`area_seed`), not from home. Started from home, the
reference YuMi's solutions switched branch across the line y = -0.12 m (the first joint +0.8 rad on one side,
-0.9 on the other, every pose exact): 137 of 13,291 pairs of training targets within 5 mm had last commands
more than 0.5 rad apart, and the CNN's latents of the evaluation scenes near that line were off by up to 0.9
standard deviations (0.09 on average). From the centre's posture one branch covers the whole area (measured
along lines x = 0.30, 0.36, 0.42 m, y -0.23..0.07 m; ``benchmarks/picking_consistency.py``).
"""

from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from armfleet.errors import ConfigError
from armfleet.picking.scene import AREA_CENTER, GRASP_HEIGHT
from armfleet.planning.trajectory import min_jerk
from armfleet.robots.ik import stack_params
from armfleet.robots.kinematics import KinParams, chain_frames, jacobian_from_frames

#: height of the pre-grasp pose above the grasp point (m)
APPROACH = 0.08
#: approach commands (joint space) and descent commands (straight down) of the 14
N_APPROACH, N_DESCENT = 10, 4
DOWN = np.array([0.0, 0.0, -1.0])


@dataclasses.dataclass(frozen=True)
class PoseIKConfig:
    """Settings of :func:`pose_ik`: tolerances in metres and radians (tool-axis tilt)."""

    iterations: int = 120
    damping: float = 0.02
    null_gain: float = 0.1
    max_step: float = 0.2
    tolerance: float = 1e-3
    tilt_tolerance: float = 0.02

    def __post_init__(self):
        if self.iterations < 1 or not (self.damping > 0 and self.tolerance > 0 and self.tilt_tolerance > 0):
            raise ConfigError(f"invalid pose IK config {self}")


def _pose_one(params: KinParams, target, q0, home, lower, upper, cfg: PoseIKConfig):
    down = jnp.asarray(DOWN, q0.dtype)
    eye = jnp.eye(6, dtype=q0.dtype)

    def body(i, q):
        fr = chain_frames(params, q, jnp)
        e = jnp.concatenate([target - fr.points[-1], jnp.cross(fr.tip_rot[:, 2], down)])
        jac = jnp.concatenate([jacobian_from_frames(fr, jnp), fr.axes.T])
        gain = cfg.null_gain * jnp.maximum(0.0, 1.0 - i / (0.7 * cfg.iterations))
        pull = gain * (home - q)
        dq = jac.T @ jnp.linalg.solve(jac @ jac.T + cfg.damping**2 * eye, e - jac @ pull) + pull
        dq = dq * jnp.minimum(1.0, cfg.max_step / (jnp.linalg.norm(dq) + 1e-12))
        return jnp.clip(q + dq, lower, upper)

    q = jax.lax.fori_loop(0, cfg.iterations, body, q0)
    fr = chain_frames(params, q, jnp)
    return q, jnp.linalg.norm(target - fr.points[-1]), jnp.arccos(jnp.clip(-fr.tip_rot[2, 2], -1.0, 1.0))


#: a call of N <= PAD_UP_TO targets runs as one call of SMALL_ROWS rows (N <= 8) or in chunks of CHUNK_ROWS rows,
#: its last one padded by repeating its last row: two programs for every small call, where a tiny picking run
#: compiled a program per batch size (3.5 s each on 2 cores; the test suite 7 of them). A row's bits do not
#: depend on the chunking at these sizes (the rows are independent; measured: batches of 8 to 256 rows equal to
#: chunks of 64 bit for bit, 3 grippers; test_picking checks it); larger batches keep their own size, as before
#: (at 590 rows and more, measured, XLA's batched code rounds differently from a smaller batch's)
PAD_UP_TO = 256
SMALL_ROWS, CHUNK_ROWS = 8, 64


def _chunk(n: int) -> int:
    """The rows of each compiled call for a call of n targets."""
    return SMALL_ROWS if n <= SMALL_ROWS else CHUNK_ROWS if n <= PAD_UP_TO else n


@partial(jax.jit, static_argnames="cfg")
def _pose_batch(params, targets, q0, home, lower, upper, cfg):
    return jax.vmap(_pose_one, in_axes=(None, 0, 0, None, None, None, None))(params, targets, q0, home, lower,
                                                                            upper, cfg)


def pose_ik(robot, targets, q0=None, *, cfg: PoseIKConfig = PoseIKConfig()):
    """Grasp postures of ``robot`` for tool points ``targets`` (N, 3) with the tool pointing down.

    q0 (N, 7) or (7,): start postures (default home). Returns q (N, 7) float64, position error (N,) in metres
    and tilt of the tool axis from the vertical (N,) in radians, both measured in float64."""
    targets = np.asarray(targets, dtype=np.float64).reshape(-1, 3)
    q0 = np.broadcast_to(robot.home if q0 is None else np.asarray(q0, np.float64), targets.shape[:1] + (7,))
    params = jax.tree_util.tree_map(lambda a: jnp.asarray(a[0]), stack_params([robot]))
    limits = [jnp.asarray(getattr(robot, f), jnp.float32) for f in ("home", "lower", "upper")]
    n, rows = len(targets), _chunk(len(targets))
    if n == 0:
        return np.empty((0, 7)), np.empty(0), np.empty(0)
    total = -(-n // rows) * rows
    t, s = (np.concatenate([a, np.repeat(a[-1:], total - n, axis=0)]).astype(np.float32) for a in (targets, q0))
    q = np.concatenate([np.asarray(_pose_batch(params, t[i:i + rows], s[i:i + rows], *limits, cfg)[0])
                        for i in range(0, total, rows)])[:n].astype(np.float64)
    fr = chain_frames(robot.kin_params(), q)
    return q, np.linalg.norm(fr.points[:, -1] - targets, axis=-1), np.arccos(np.clip(-fr.tip_rot[:, 2, 2], -1, 1))


def area_seed(robot, *, cfg: PoseIKConfig = PoseIKConfig()) -> np.ndarray:
    """The start posture (7,) of every pre-grasp IK of ``robot``: its pre-grasp pose above the picking area's
    centre, solved from home (module docstring: one IK branch over the whole area)."""
    centre = np.array([*AREA_CENTER, GRASP_HEIGHT + APPROACH])
    return pose_ik(robot, centre[None], cfg=cfg)[0][0]


def grasp_motion(robot, grasps, *, cfg: PoseIKConfig = PoseIKConfig()):
    """The reference motion of ``robot`` to grasp points ``grasps`` (N, 3).

    Returns commands (N, 14, 7) in radians and valid (N,) bool: every pose within the IK tolerances, and no
    descent step turning a joint by more than 0.35 rad (a flip of the wrist between two poses 2 cm apart). Each
    target's motion depends on that target alone (the IK starts from :func:`area_seed`)."""
    grasps = np.asarray(grasps, dtype=np.float64).reshape(-1, 3)
    n = len(grasps)
    lift = np.array([0.0, 0.0, APPROACH])
    q_pre, e_pre, t_pre = pose_ik(robot, grasps + lift, area_seed(robot, cfg=cfg), cfg=cfg)
    poses, ok = [], (e_pre < cfg.tolerance) & (t_pre < cfg.tilt_tolerance)
    q = q_pre
    for frac in np.arange(N_DESCENT - 1, -1, -1) / N_DESCENT:
        q_new, e, t = pose_ik(robot, grasps + frac * lift, q, cfg=cfg)
        ok &= (e < cfg.tolerance) & (t < cfg.tilt_tolerance) & (np.abs(q_new - q).max(axis=-1) < 0.35)
        poses.append(q_new)
        q = q_new
    s = min_jerk(np.arange(1, N_APPROACH + 1) / N_APPROACH)
    approach = robot.home + s[None, :, None] * (q_pre - robot.home)[:, None, :]
    commands = np.concatenate([approach, np.stack(poses, axis=1)], axis=1)
    assert commands.shape == (n, N_APPROACH + N_DESCENT, 7)
    return commands, ok


def lift_motion(robot, q_grasp, height: float = 0.1, *, cfg: PoseIKConfig = PoseIKConfig()):
    """The fixed lift macro: postures (N, 7) with the tool ``height`` m straight above where ``robot``'s own
    kinematic model puts it at ``q_grasp`` (N, 7) (a pure translation, so a wrong gripper length in the model
    does not change it)."""
    q_grasp = np.asarray(q_grasp, np.float64).reshape(-1, 7)
    above = robot.fk(q_grasp) + np.array([0.0, 0.0, height])
    return pose_ik(robot, above, q_grasp, cfg=cfg)[0]
