"""One pick in MuJoCo: the 14 commands to the grasp pose, then the fixed macro (close the gripper, lift).

Timeline (simulated seconds): the commands from home are executed by the position controller, linearly
interpolated, ``SEGMENT`` s each or longer where the tool point would move faster than ``MAX_TCP_SPEED`` (an
industrial controller's speed limit: the reference motion peaks at 0.20 m/s, so it keeps its timing; a decoded
motion that ends with a 13 cm drop in one step would otherwise arrive at 0.65 m/s and overshoot into the table:
measured on one seed of ours, table collisions fell from 24% to 1.5% of the picks with the limit); ``SETTLE`` s
to come to rest; the gripper closes over ``CLOSE`` s; the arm goes straight up ``LIFT_HEIGHT`` m over ``LIFT``
s (the lift posture comes from the controller's kinematic model, see :func:`armfleet.picking.ik.lift_motion`)
and holds ``HOLD`` s.

Success (robosuite's Lift convention plus the hold): at the end the target's centre is at least ``MIN_LIFT`` m
above where it started and both finger pads touch it. A pick also fails when the arm's collision stop trips: a
force above ``TABLE_FORCE`` N between the gripper and the table (sampled at 50 Hz), as the real YuMi stops on a
collision.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from armfleet.picking.robot import FINGER_STROKE
from armfleet.picking.scene import TIMESTEP, Camera, build_model, reset_home
from armfleet.robots.sim import _mujoco

SEGMENT, SETTLE, CLOSE, LIFT, HOLD = 0.2, 0.3, 0.5, 0.8, 0.3
#: the controller's tool-point speed limit (m/s) between two commands
MAX_TCP_SPEED = 0.2
LIFT_HEIGHT = 0.1
MIN_LIFT = 0.04
TABLE_FORCE = 15.0
CHECK_EVERY = 10


@dataclasses.dataclass(frozen=True)
class PickResult:
    """success; lifted (m, the target's rise); held (both pads touch the target at the end); collision (the
    collision stop tripped); grasp_error (m, the tool point at rest before closing minus the grasp point)."""

    success: bool
    lifted: float
    held: bool
    collision: bool
    grasp_error: float


def segment_times(robot, path) -> np.ndarray:
    """Times (n,) at which the controller reaches each posture of ``path`` (n, 7) rad, from 0: each segment lasts
    ``SEGMENT`` s, or as long as its tool-point distance takes at ``MAX_TCP_SPEED``."""
    step = np.linalg.norm(np.diff(robot.fk(np.asarray(path, float)), axis=0), axis=-1)
    return np.concatenate([[0.0], np.cumsum(np.maximum(SEGMENT, step / MAX_TCP_SPEED))])


class PickSim:
    """The physics of one scene for one robot: build once, run several picks (each from the same initial state)."""

    def __init__(self, robot, scene):
        mujoco = _mujoco()
        self.mujoco, self.robot, self.scene = mujoco, robot, scene
        self.model = build_model(robot, scene)
        self.data = mujoco.MjData(self.model)
        ids = lambda kind, name: mujoco.mj_name2id(self.model, kind, name)  # noqa: E731
        self.target_geom = ids(mujoco.mjtObj.mjOBJ_GEOM, "obj0")
        self.target_body = ids(mujoco.mjtObj.mjOBJ_BODY, "obj0")
        self.pads = {ids(mujoco.mjtObj.mjOBJ_GEOM, "pad_r"), ids(mujoco.mjtObj.mjOBJ_GEOM, "pad_l")}
        self.table = ids(mujoco.mjtObj.mjOBJ_GEOM, "table")
        self.tool = ids(mujoco.mjtObj.mjOBJ_SITE, "tool")
        self._gripper = np.array(sorted(self.pads | {ids(mujoco.mjtObj.mjOBJ_GEOM, "palm")}))

    def _table_force(self) -> float:
        geom = self.data.contact.geom[:self.data.ncon]
        hit = np.flatnonzero((geom == self.table).any(axis=1) & np.isin(geom, self._gripper).any(axis=1))
        worst, force = 0.0, np.zeros(6)
        for i in hit:
            self.mujoco.mj_contactForce(self.model, self.data, int(i), force)
            worst = max(worst, abs(force[0]))
        return worst

    def _pads_touching(self) -> bool:
        geom = self.data.contact.geom[:self.data.ncon]
        with_target = geom[(geom == self.target_geom).any(axis=1)]
        return self.pads <= set(with_target.ravel().tolist())

    def run(self, commands, lift_q, *, frames=None, camera=None, every: int = 20) -> PickResult:
        """Execute ``commands`` (14, 7) rad and the macro with lift posture ``lift_q`` (7,). With ``frames`` (a
        list), append an RGB frame of ``camera`` (a :class:`mujoco.MjvCamera`, default the fixed camera) every
        ``every`` steps."""
        mujoco, model, data = self.mujoco, self.model, self.data
        reset_home(model, data, self.robot)
        renderer = Camera(model, (240, 320)) if frames is not None else None
        path = np.concatenate([self.robot.home[None], np.asarray(commands, float)])
        t_cmd = segment_times(self.robot, path)
        z0 = float(data.xpos[self.target_body, 2])
        collision, step = False, 0

        def advance(ctrl_arm, ctrl_grip):
            nonlocal collision, step
            data.ctrl[:7] = ctrl_arm
            data.ctrl[7] = ctrl_grip
            mujoco.mj_step(model, data)
            if step % CHECK_EVERY == 0:  # the collision stop samples the contact forces at 50 Hz
                collision = collision or self._table_force() > TABLE_FORCE
            if renderer is not None and step % every == 0:
                frames.append(renderer.render(data, camera if camera is not None else "front"))
            step += 1

        t = np.minimum(np.arange(int(round((t_cmd[-1] + SETTLE) / TIMESTEP))) * TIMESTEP, t_cmd[-1])
        ctrl = np.stack([np.interp(t, t_cmd, path[:, j]) for j in range(7)], axis=1)
        for c in ctrl:
            advance(c, FINGER_STROKE)
            if collision:
                break
        grasp_error = float(np.linalg.norm(data.site_xpos[self.tool] - self.scene.grasp_point))
        if not collision:
            for k in range(int(round(CLOSE / TIMESTEP))):
                advance(path[-1], FINGER_STROKE * max(0.0, 1.0 - (k + 1) * TIMESTEP / (0.5 * CLOSE)))
            n_lift = int(round(LIFT / TIMESTEP))
            rise = np.asarray(lift_q, float) - path[-1]
            for k in range(n_lift + int(round(HOLD / TIMESTEP))):
                advance(path[-1] + min(1.0, (k + 1) / n_lift) * rise, 0.0)
        if renderer is not None:
            renderer.close()
        lifted = float(data.xpos[self.target_body, 2]) - z0
        held = (not collision) and self._pads_touching()
        return PickResult(bool(held and lifted >= MIN_LIFT and not collision), lifted, bool(held), bool(collision),
                          grasp_error)
