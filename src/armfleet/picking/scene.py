"""The cluttered picking scene: the physical YuMi, a table, a red target among distractors, a fixed camera.

Built with :class:`mujoco.MjSpec` from the robot description (:class:`~armfleet.robots.Robot`) and the official
meshes of rtb-data's YuMi (coarse versions; visual only for the arm links). Physics:

- the arm: one body per joint frame of the description (so the MJCF's tool point is the description's FK by
  construction, and tested against it), hinge joints with their limits, position actuators ``ARM_KP``, gravity
  compensated as a position-controlled industrial arm does (``gravcomp``);
- the gripper: the servo gripper's base and its two prismatic fingers (stroke 0-25 mm each, coupled by an
  equality constraint as the URDF's mimic joint), one position actuator with the URDF's effort limit (20 N);
  finger collision pads are boxes on the finger meshes' inner faces, lengthened with the gripper;
- the table top at z = 0, the objects free bodies of 30-60 g, friction 1 (torsional 0.01), gravity on.

Scene: the target is the one red object (a cube, an upright cylinder or a sphere of graspable size); 2-4
distractors of other colours and shapes; every position uniform in the picking area (``AREA``), objects at least
``MIN_GAP`` apart (centres); random yaw, table shade and light. The camera is fixed, in front of the table, and
renders 92 x 184 RGB (the CNN's input, see :mod:`armfleet.picking.cnn`) with the arm at home, out of view.
"""

from __future__ import annotations

import dataclasses
from functools import lru_cache
from importlib import resources

import jax
import numpy as np

from armfleet.errors import ConfigError
from armfleet.picking.robot import FINGER_LENGTH, FINGER_ORIGIN_Z, FINGER_STROKE, GRIPPER_BASE_Z, gripper_change
from armfleet.robots.sim import _mujoco, _quat

#: the picking area on the table: centre (x, y) and half extents (m), reachable top-down by every fleet variant
AREA_CENTER = (0.36, -0.08)
AREA_HALF = (0.05, 0.13)
#: least distance between object centres (m): an open finger (25 mm + 11 mm thick) clears a neighbour
MIN_GAP = 0.07
#: the grasp point's height above the table (m): the fingertips stop this high, the pads hold the object's body
GRASP_HEIGHT = 0.008
IMAGE_SIZE = (92, 184)  # (height, width)
ARM_KP = 2000.0
ARM_DAMPING = 60.0
GRIP_KP = 2000.0
GRIP_FORCE = 20.0
TIMESTEP = 0.002
SHAPES = ("box", "cylinder", "sphere")
#: distractor colours (the target is red): blue, green, yellow, purple, orange, cyan, white
PALETTE = ((0.15, 0.3, 0.85), (0.15, 0.65, 0.2), (0.9, 0.85, 0.15), (0.55, 0.2, 0.7), (0.95, 0.55, 0.1),
           (0.1, 0.75, 0.8), (0.9, 0.9, 0.9))
RED = (0.85, 0.08, 0.08)


@dataclasses.dataclass(frozen=True)
class SceneObject:
    """One object: shape, size (m: half side of a cube; radius and half height of a cylinder; radius of a
    sphere), position on the table (x, y), yaw (rad), colour (rgb) and mass (kg)."""

    shape: str
    size: tuple[float, ...]
    xy: tuple[float, float]
    yaw: float
    rgb: tuple[float, float, float]
    mass: float

    @property
    def half_height(self) -> float:
        return self.size[1] if self.shape == "cylinder" else self.size[0]


@dataclasses.dataclass(frozen=True)
class Scene:
    """Objects (the first is the target), table shade (grey level) and light (intensity, direction)."""

    objects: tuple[SceneObject, ...]
    table_shade: float
    light: float
    light_dir: tuple[float, float, float]

    @property
    def target(self) -> SceneObject:
        return self.objects[0]

    @property
    def grasp_point(self) -> np.ndarray:
        """Where the tool point must be to grasp the target (m, world frame)."""
        return np.array([*self.target.xy, GRASP_HEIGHT])

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> Scene:
        return cls(tuple(SceneObject(o["shape"], tuple(o["size"]), tuple(o["xy"]), o["yaw"], tuple(o["rgb"]),
                                     o["mass"]) for o in d["objects"]), d["table_shade"], d["light"],
                   tuple(d["light_dir"]))


def _object(rng: np.random.Generator, xy, rgb) -> SceneObject:
    shape = SHAPES[rng.integers(3)]
    if shape == "box":
        size = (rng.uniform(0.010, 0.0125),)
    elif shape == "cylinder":
        size = (rng.uniform(0.010, 0.0125), rng.uniform(0.011, 0.015))
    else:
        size = (rng.uniform(0.011, 0.0125),)
    return SceneObject(shape, tuple(float(s) for s in size), (float(xy[0]), float(xy[1])),
                       float(rng.uniform(-np.pi, np.pi)), tuple(float(c) for c in rgb), float(rng.uniform(0.03, 0.06)))


def sample_scene(key: jax.Array) -> Scene:
    """One random scene from ``key`` (deterministic: the same key gives the same scene)."""
    rng = np.random.default_rng(np.asarray(jax.random.randint(key, (4,), 0, 2**31 - 1)).tolist())
    c, h = np.array(AREA_CENTER), np.array(AREA_HALF)
    spots = []
    n = 1 + int(rng.integers(2, 5))
    while len(spots) < n:
        p = c + rng.uniform(-1, 1, 2) * (h if not spots else h + np.array([0.01, 0.02]))
        if all(np.linalg.norm(p - s) >= MIN_GAP for s in spots):
            spots.append(p)
    colours = rng.permutation(len(PALETTE))
    objects = [_object(rng, spots[0], RED)] + [_object(rng, p, PALETTE[colours[i]]) for i, p in enumerate(spots[1:])]
    d = rng.normal(size=3) * 0.3 + np.array([0.3, 0.2, -1.0])
    return Scene(tuple(objects), float(rng.uniform(0.55, 0.8)), float(rng.uniform(0.5, 0.9)),
                 tuple(float(v) for v in d / np.linalg.norm(d)))


def sample_scenes(key: jax.Array, n: int) -> list[Scene]:
    """``n`` scenes, scene ``i`` from ``fold_in(key, i)``."""
    return [sample_scene(jax.random.fold_in(key, i)) for i in range(n)]


@lru_cache(maxsize=1)
def mesh_dir():
    """The YuMi meshes of rtb-data (the ``picking`` extra)."""
    try:
        root = resources.files("rtbdata")
    except ModuleNotFoundError as exc:
        raise ConfigError("the picking experiment needs the YuMi meshes of rtb-data: pip install "
                          "'armfleet[picking]' (rtb-data==1.1.0)") from exc
    return root / "xacro" / "yumi_description" / "meshes"


def build_spec(robot, scene: Scene | None = None):
    """The :class:`mujoco.MjSpec` of ``robot`` (a picking YuMi) in ``scene`` (None: the table alone)."""
    mujoco = _mujoco()
    meshes = mesh_dir()
    d = gripper_change(robot)
    spec = mujoco.MjSpec()
    spec.modelname = "armfleet picking"
    spec.compiler.degree = False
    spec.option.timestep = TIMESTEP
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.noslip_iterations = 3
    spec.visual.global_.offwidth, spec.visual.global_.offheight = 640, 480
    spec.visual.quality.shadowsize = 0
    world = spec.worldbody
    shade = 0.7 if scene is None else scene.table_shade
    light = 0.7 if scene is None else scene.light
    light_dir = (0.3, 0.2, -1.0) if scene is None else scene.light_dir
    world.add_light(pos=[0.6, -0.1, 1.5], dir=list(light_dir), castshadow=False, diffuse=[light] * 3)
    world.add_light(pos=[0.0, 0.0, 2.0], dir=[0, 0, -1], castshadow=False, diffuse=[0.3] * 3,
                    type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    world.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[0.35, 0.0, -0.02], size=[0.45, 0.6, 0.02],
                   rgba=[shade, shade * 0.9, shade * 0.8, 1], friction=[1.0, 0.01, 0.0001])
    world.add_camera(name="front", pos=[0.78, AREA_CENTER[1], 0.42], xyaxes=[0, 1, 0, -0.6987, 0, 0.7154],
                     fovy=16.0)
    for name in ["body"] + [f"link_{i}" for i in range(1, 8)]:
        spec.add_mesh(name=name, file=str(meshes / "coarse" / f"{name}.stl"))
    spec.add_mesh(name="gripper_base", file=str(meshes / "gripper" / "coarse" / "base.stl"))
    spec.add_mesh(name="finger", file=str(meshes / "gripper" / "coarse" / "finger.stl"),
                  scale=[1.0, 1.0, (FINGER_LENGTH + d) / FINGER_LENGTH])
    visual = dict(contype=0, conaffinity=0, group=1, type=mujoco.mjtGeom.mjGEOM_MESH, density=0)
    body = world.add_body(name="base", pos=robot.base_xyz, quat=_quat(robot.base_rpy))
    body.add_geom(meshname="body", rgba=[0.75, 0.75, 0.75, 1], **visual)
    for i in range(7):
        body = body.add_body(name=f"link{i + 1}", pos=robot.origin_xyz[i], quat=_quat(robot.origin_rpy[i]),
                             mass=1.0, inertia=[0.01, 0.01, 0.01], gravcomp=1.0)
        body.explicitinertial = True
        body.add_joint(name=f"j{i + 1}", type=mujoco.mjtJoint.mjJNT_HINGE, axis=robot.axes[i],
                       range=[robot.lower[i], robot.upper[i]], limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                       damping=ARM_DAMPING, armature=0.1)
        if np.all(robot.link_scale == 1):  # the meshes fit the nominal links only
            body.add_geom(meshname=f"link_{i + 1}", rgba=[0.85, 0.85, 0.85, 1], **visual)
    # the tool point in the last joint frame: the description's tip (gripper base at GRIPPER_BASE_Z, yawed pi)
    body.add_site(name="tool", pos=robot.tip_xyz, size=[0.004, 0, 0], rgba=[1, 0, 0, 0.0])
    grip = body.add_body(name="gripper", pos=[0, 0, GRIPPER_BASE_Z], quat=_quat(robot.tip_rpy), mass=0.2,
                         inertia=[1e-4] * 3, gravcomp=1.0)
    grip.explicitinertial = True
    grip.add_geom(meshname="gripper_base", rgba=[0.8, 0.8, 0.8, 1], **visual)
    grip.add_geom(name="palm", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[0, 0, 0.0465], size=[0.04, 0.034, 0.0465],
                  rgba=[0, 0, 0, 0], group=3)
    length = FINGER_LENGTH + d
    for side, y, yaw in (("r", -0.0065, 0.0), ("l", 0.0065, np.pi)):
        finger = grip.add_body(name=f"finger_{side}", pos=[0, y, FINGER_ORIGIN_Z], quat=_quat([0, 0, yaw]),
                               mass=0.01, inertia=[1e-6] * 3, gravcomp=1.0)
        finger.explicitinertial = True
        finger.add_joint(name=f"finger_{side}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[-1, 0, 0],
                         range=[0, FINGER_STROKE], limited=mujoco.mjtLimited.mjLIMITED_TRUE, damping=1.0,
                         armature=0.01)
        finger.add_geom(meshname="finger", rgba=[0.45, 0.45, 0.45, 1], **visual)
        finger.add_geom(name=f"pad_{side}", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[-0.0055, 0.0061, length / 2],
                        size=[0.0055, 0.0106, length / 2], rgba=[0, 0, 0, 0], group=3, friction=[1.0, 0.01, 0.0001],
                        condim=4, solref=[0.005, 1.0])
    eq = spec.add_equality(type=mujoco.mjtEq.mjEQ_JOINT, name1="finger_l", name2="finger_r")
    eq.data[:5] = [0, 1, 0, 0, 0]
    for i in range(7):
        act = spec.add_actuator(name=f"a{i + 1}", target=f"j{i + 1}", trntype=mujoco.mjtTrn.mjTRN_JOINT,
                                ctrlrange=[robot.lower[i], robot.upper[i]],
                                ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE)
        act.set_to_position(kp=ARM_KP)
    act = spec.add_actuator(name="grip", target="finger_r", trntype=mujoco.mjtTrn.mjTRN_JOINT,
                            ctrlrange=[0, FINGER_STROKE], ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE,
                            forcerange=[-GRIP_FORCE, GRIP_FORCE], forcelimited=mujoco.mjtLimited.mjLIMITED_TRUE)
    act.set_to_position(kp=GRIP_KP)
    for k, obj in enumerate(() if scene is None else scene.objects):
        b = world.add_body(name=f"obj{k}", pos=[*obj.xy, obj.half_height], quat=_quat([0, 0, obj.yaw]))
        b.add_freejoint(name=f"obj{k}")
        kind = {"box": mujoco.mjtGeom.mjGEOM_BOX, "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
                "sphere": mujoco.mjtGeom.mjGEOM_SPHERE}[obj.shape]
        size = [obj.size[0]] * 3 if obj.shape == "box" else [*obj.size, 0, 0][:3]
        b.add_geom(name=f"obj{k}", type=kind, size=size, rgba=[*obj.rgb, 1], mass=obj.mass,
                   friction=[1.0, 0.01, 0.0001], condim=4)
    return spec


def build_model(robot, scene: Scene | None = None):
    """The compiled :class:`mujoco.MjModel` of :func:`build_spec`."""
    return build_spec(robot, scene).compile()


def reset_home(model, data, robot) -> None:
    """Arm at home, gripper open, objects at rest on the table; actuators holding that."""
    mujoco = _mujoco()
    mujoco.mj_resetData(model, data)
    data.qpos[:7] = robot.home
    data.qpos[7:9] = FINGER_STROKE
    data.ctrl[:7] = robot.home
    data.ctrl[7] = FINGER_STROKE
    mujoco.mj_forward(model, data)


class Camera:
    """Offscreen renderer of the fixed camera at :data:`IMAGE_SIZE`; one per model."""

    def __init__(self, model, size=IMAGE_SIZE):
        mujoco = _mujoco()
        try:
            self.renderer = mujoco.Renderer(model, size[0], size[1])
        except Exception as exc:  # mujoco raises plain exceptions when no GL context can be made
            raise ConfigError(f"the picking camera needs OpenGL through EGL ({exc}): install libegl1 and libgl1, "
                              "or MUJOCO_GL=osmesa with libosmesa6") from exc

    def render(self, data, camera: str = "front") -> np.ndarray:
        self.renderer.update_scene(data, camera)
        return self.renderer.render().copy()

    def close(self):
        self.renderer.close()


def render_scenes(robot, scenes, progress=None) -> np.ndarray:
    """Camera images (N, 92, 184, 3) uint8 of ``scenes`` with ``robot`` at home (deterministic). One OpenGL
    context for all; one compiled model and its render context per scene (its objects differ).
    ``progress(done, total)`` every 50 scenes."""
    mujoco = _mujoco()
    height, width = IMAGE_SIZE
    images = np.empty((len(scenes), height, width, 3), np.uint8)
    try:
        gl = mujoco.GLContext(width, height)
        gl.make_current()
    except Exception as exc:  # mujoco raises plain exceptions when no GL context can be made
        raise ConfigError(f"the picking camera needs OpenGL through EGL ({exc}): install libegl1 and libgl1, "
                          "or MUJOCO_GL=osmesa with libosmesa6") from exc
    try:
        rect = mujoco.MjrRect(0, 0, width, height)
        option, cam = mujoco.MjvOption(), mujoco.MjvCamera()
        cam.type, cam.fixedcamid = mujoco.mjtCamera.mjCAMERA_FIXED, 0
        for i, scene in enumerate(scenes):
            model = build_model(robot, scene)
            data = mujoco.MjData(model)
            reset_home(model, data, robot)
            context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, context)
            view = mujoco.MjvScene(model, 200)
            mujoco.mjv_updateScene(model, data, option, None, cam, mujoco.mjtCatBit.mjCAT_ALL, view)
            mujoco.mjr_render(rect, view, context)
            mujoco.mjr_readPixels(images[i], None, rect, context)
            context.free()
            if progress is not None and ((i + 1) % 50 == 0 or i + 1 == len(scenes)):
                progress(i + 1, len(scenes))
    finally:
        gl.free()
    return images[:, ::-1]  # OpenGL's rows run bottom-up
