"""MuJoCo playback of joint trajectories on a robot built from its description (``armfleet simulate``).

The model: a chain of bodies at the robot's joint origins (each with a nominal 0.5 kg point inertia, so
zero-length links are valid), hinge joints about its axes with its limits, a
capsule of ``link_radius`` from each joint to the next, a site at the tool point, a table plane at z = 0, and
one position actuator per joint (gain ``KP``, joint damping ``DAMPING``: critically damped with the armature).
Gravity and contacts are off: the playback checks kinematics and tracking, not payload (collisions are
checked by armfleet's capsule model before a trajectory is written). Commands are interpolated linearly
in time over ``duration``, as a position controller executes them.
"""

from __future__ import annotations

import os

import numpy as np

from armfleet.errors import ConfigError
from armfleet.robots.transforms import rpy_matrix

KP = 400.0
DAMPING = 40.0
ARMATURE = 1.0
TIMESTEP = 0.002
#: trajectories rendered into a video (all are simulated and reported)
VIDEO_TRAJECTORIES = 4


def _mujoco():
    """``mujoco``, imported headless (``MUJOCO_GL=egl`` unless set); a broken OpenGL backend, which fails the
    import itself, is one clear error naming the libraries."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        import mujoco
    except Exception as exc:  # the GL bindings raise AttributeError/ImportError/OSError when no library loads
        raise ConfigError(f"MuJoCo could not load its OpenGL backend MUJOCO_GL={os.environ['MUJOCO_GL']} "
                          f"({type(exc).__name__}: {exc}): install libegl1 and libgl1 (Debian/Ubuntu) for egl, or "
                          "libosmesa6 for MUJOCO_GL=osmesa") from exc
    return mujoco


def _quat(rpy) -> np.ndarray:
    mujoco = _mujoco()

    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rpy_matrix(np.asarray(rpy, float)).reshape(-1))
    return quat


def build_model(robot, markers=None):
    """The :class:`mujoco.MjModel` of ``robot`` built with :class:`mujoco.MjSpec` (see the module docstring);
    names and values go in as data, never spliced into XML. ``markers`` (M, 3): goal positions drawn as small
    green spheres (no physics)."""
    mujoco = _mujoco()

    spec = mujoco.MjSpec()
    spec.modelname = "armfleet robot"
    spec.compiler.degree = False
    spec.option.timestep = TIMESTEP
    spec.option.gravity = [0.0, 0.0, 0.0]
    spec.visual.global_.offwidth, spec.visual.global_.offheight = 640, 480
    tex = spec.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D,
                           builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, rgb1=[0.85, 0.85, 0.85],
                           rgb2=[0.7, 0.7, 0.7], width=64, height=64)
    mat = spec.add_material(name="grid", texrepeat=[8, 8])
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
    world = spec.worldbody
    world.add_light(pos=[0.5, -1.0, 2.0], dir=[-0.2, 0.5, -1.0], castshadow=False)  # shadows cost 5x per frame
    # the plane's third size is its rendering grid's spacing: 5 cm, not 1 cm, cut a 320 x 240 frame's software (EGL)
    # rendering from 34 to 13 ms CPU with no pixel moving by more than 1 of 255 (measured, one Panda frame)
    world.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[1.5, 1.5, 0.05], material="grid",
                   contype=0, conaffinity=0)
    for m in [] if markers is None else np.asarray(markers, float):
        world.add_site(pos=m, size=[0.02, 0, 0], rgba=[0.1, 0.8, 0.2, 1])
    r = robot.link_radius
    capsule = mujoco.mjtGeom.mjGEOM_CAPSULE
    body = world.add_body(name="base", pos=robot.base_xyz, quat=_quat(robot.base_rpy))
    body.add_geom(type=capsule, fromto=[0, 0, 0, *robot.origin_xyz[0]], size=[r, 0, 0], rgba=[0.5, 0.5, 0.5, 1],
                  contype=0, conaffinity=0)
    nxt = list(robot.origin_xyz[1:]) + [robot.tip_xyz]
    for i in range(7):
        body = body.add_body(name=f"link{i + 1}", pos=robot.origin_xyz[i], quat=_quat(robot.origin_rpy[i]),
                             mass=0.5, inertia=[0.005, 0.005, 0.005])
        body.explicitinertial = True
        body.add_joint(name=f"j{i + 1}", type=mujoco.mjtJoint.mjJNT_HINGE, axis=robot.axes[i],
                       range=[robot.lower[i], robot.upper[i]], limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                       damping=DAMPING, armature=ARMATURE)
        seg = np.asarray(nxt[i])
        if np.linalg.norm(seg) > 1e-6:
            body.add_geom(type=capsule, fromto=[0, 0, 0, *seg], size=[r, 0, 0], mass=0, rgba=[0.9, 0.55, 0.1, 0.5],
                          contype=0, conaffinity=0)
    body.add_site(name="tool", pos=robot.tip_xyz, size=[0.02, 0, 0], rgba=[1, 0, 0, 1])
    for i in range(7):
        act = spec.add_actuator(name=f"a{i + 1}", target=f"j{i + 1}", trntype=mujoco.mjtTrn.mjTRN_JOINT,
                                ctrlrange=[robot.lower[i], robot.upper[i]],
                                ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE)
        act.set_to_position(kp=KP)
    return spec.compile()


def simulate(robot, trajectories, *, duration: float = 5.0, video=None, fps: int = 10, size=(320, 240),
             overwrite: bool = False, goals=None, progress=None):
    """Play trajectories (G, 14, 7) from home. Returns final tool positions (G, 3) and the largest joint tracking
    error (rad) after settling. With ``video``, writes a GIF or MP4 of the first ``VIDEO_TRAJECTORIES``
    trajectories and a PNG still of the first one's reached pose; ``goals`` (G, 3) are drawn as green spheres.
    ``progress(done, total)`` after each trajectory."""
    mujoco = _mujoco()

    trajectories = np.asarray(trajectories, dtype=float)
    model = build_model(robot, markers=goals)
    data = mujoco.MjData(model)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tool")
    frames, finals, worst, still = [], [], 0.0, None
    renderer = None
    if video is not None:
        try:
            renderer = mujoco.Renderer(model, size[1], size[0])
        except Exception as exc:  # mujoco raises plain exceptions when no GL context can be made
            raise ConfigError(f"rendering a video needs OpenGL through EGL (MUJOCO_GL={os.environ.get('MUJOCO_GL')}), "
                              f"which failed ({exc}): install libegl1 and libgl1 (Debian/Ubuntu), or MUJOCO_GL=osmesa "
                              "with libosmesa6, or leave out --video") from exc
        cam = mujoco.MjvCamera()
        # between the base and the goals (or a point in front of the base)
        aim = np.mean(goals, axis=0) if goals is not None else robot.base_xyz + np.array([0.35, 0.0, 0.3])
        cam.lookat[:] = 0.5 * (aim + robot.base_xyz) + np.array([0.0, 0.0, 0.15])
        cam.distance, cam.azimuth, cam.elevation = 1.6, 135.0, -20.0
    settle = 0.5
    n_steps = int(round((duration + settle) / TIMESTEP))
    frame_every = max(1, int(round(1.0 / (fps * TIMESTEP))))
    times = np.minimum(np.arange(n_steps) * TIMESTEP, duration)  # each step's command time (s), held at the end
    settled = np.arange(n_steps) * TIMESTEP > duration
    for g, traj in enumerate(trajectories):
        render = renderer is not None and g < VIDEO_TRAJECTORIES
        path = np.concatenate([robot.home[None], traj])
        t_cmd = np.linspace(0.0, duration, len(path))
        # the commands of every step (n_steps, 7): the path interpolated linearly in time, as a position
        # controller is fed (np.interp of all the times at once: the values of one call per step and joint)
        targets = np.stack([np.interp(times, t_cmd, path[:, j]) for j in range(7)], axis=1)
        mujoco.mj_resetData(model, data)
        data.qpos[:] = robot.home
        mujoco.mj_forward(model, data)
        for k in range(n_steps):
            data.ctrl[:] = targets[k]
            mujoco.mj_step(model, data)
            worst = max(worst, float(np.abs(data.qpos - targets[k]).max())) if settled[k] else worst
            if render and k % frame_every == 0:
                renderer.update_scene(data, cam)
                frames.append(renderer.render().copy())
        if render and still is None:  # the reached pose, at full size
            big = mujoco.Renderer(model, 2 * size[1], 2 * size[0])
            big.update_scene(data, cam)
            still = big.render().copy()
            big.close()
        finals.append(data.site_xpos[site].copy())
        if progress is not None:
            progress(g + 1, len(trajectories))
    if renderer is not None:
        renderer.close()
        write_video(video, frames, fps, still=still, overwrite=overwrite)
    return np.array(finals), worst


def write_video(path, frames, fps: int, *, still=None, overwrite: bool = False) -> None:
    """Write ``frames`` (uint8 H x W x 3) as a GIF (Pillow) or an MP4 (the ffmpeg that imageio-ffmpeg ships), and
    ``still`` (default the last frame) as a PNG beside it."""
    import io
    import tempfile
    from pathlib import Path

    from PIL import Image

    from armfleet.io import atomic_write_bytes

    path = Path(path)
    if path.suffix.lower() == ".gif":
        # one palette for the clip, from every 10th frame (a scene of few colours): a palette per frame took 6x as
        # long (measured: 2.1 against 0.35 s for 220 frames of 320 x 240) for a GIF 3.6x the size; the shared one
        # is off by under 1/255 per channel on average
        palette = Image.fromarray(np.concatenate(frames[::10], axis=0)).quantize(256)
        images = [Image.fromarray(f).quantize(palette=palette, dither=Image.Dither.NONE) for f in frames]
        buf = io.BytesIO()
        images[0].save(buf, format="GIF", save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
        data = buf.getvalue()
    elif path.suffix.lower() == ".mp4":
        import imageio_ffmpeg

        with tempfile.TemporaryDirectory() as tmp:
            name = str(Path(tmp) / "video.mp4")
            height, width = frames[0].shape[:2]
            writer = imageio_ffmpeg.write_frames(name, (width, height), fps=fps, macro_block_size=1,
                                                 output_params=["-loglevel", "error"])
            writer.send(None)
            for f in frames:
                writer.send(np.ascontiguousarray(f))
            writer.close()
            data = Path(name).read_bytes()
    else:
        raise ConfigError(f"unknown video format {path.suffix!r}: use .gif or .mp4")
    png = io.BytesIO()
    Image.fromarray(frames[-1] if still is None else still).save(png, format="PNG")
    atomic_write_bytes(path, data, overwrite=overwrite)
    atomic_write_bytes(path.with_suffix(".png"), png.getvalue(), overwrite=overwrite)
