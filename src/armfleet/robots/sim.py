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


def _quat(rpy) -> str:
    m = rpy_matrix(np.asarray(rpy, float))
    w = np.sqrt(max(1e-12, 1.0 + m[0, 0] + m[1, 1] + m[2, 2])) / 2
    x = (m[2, 1] - m[1, 2]) / (4 * w)
    y = (m[0, 2] - m[2, 0]) / (4 * w)
    z = (m[1, 0] - m[0, 1]) / (4 * w)
    return _v([w, x, y, z])


def _v(x) -> str:
    return " ".join(repr(float(a)) for a in x)


def mjcf(robot) -> str:
    """The MJCF text of ``robot`` (see the module docstring)."""
    r = robot.link_radius
    body = [f'<body name="base" pos="{_v(robot.base_xyz)}" quat="{_quat(robot.base_rpy)}">']
    close = ["</body>"]
    nxt = list(robot.origin_xyz[1:]) + [robot.tip_xyz]
    first = robot.origin_xyz[0]
    body.append(f'<geom type="capsule" fromto="0 0 0 {_v(first)}" size="{r}" rgba=".5 .5 .5 1"/>')
    for i in range(7):
        lo, hi = float(robot.lower[i]), float(robot.upper[i])
        body.append(f'<body name="link{i + 1}" pos="{_v(robot.origin_xyz[i])}" quat="{_quat(robot.origin_rpy[i])}">')
        body.append('<inertial pos="0 0 0" mass="0.5" diaginertia="0.005 0.005 0.005"/>')
        body.append(f'<joint name="j{i + 1}" type="hinge" axis="{_v(robot.axes[i])}" range="{lo!r} {hi!r}" '
                    f'limited="true" damping="{DAMPING}" armature="{ARMATURE}"/>')
        seg = np.asarray(nxt[i])
        if np.linalg.norm(seg) > 1e-6:
            body.append(f'<geom type="capsule" fromto="0 0 0 {_v(seg)}" size="{r}" mass="0" rgba=".9 .55 .1 1"/>')
        close.append("</body>")
    body.append(f'<site name="tool" pos="{_v(robot.tip_xyz)}" size="0.015" rgba="1 0 0 1"/>')
    actuators = "".join(f'<position joint="j{i + 1}" kp="{KP}" ctrlrange="{_v([robot.lower[i], robot.upper[i]])}" '
                        'ctrllimited="true"/>' for i in range(7))
    return (
        f'<mujoco model="{robot.name}"><compiler angle="radian"/>'
        f'<option timestep="{TIMESTEP}" gravity="0 0 0"/>'
        '<visual><global offwidth="640" offheight="480"/></visual>'
        '<default><geom contype="0" conaffinity="0"/></default>'
        '<asset><texture name="grid" type="2d" builtin="checker" rgb1=".85 .85 .85" rgb2=".7 .7 .7" width="64" '
        'height="64"/><material name="grid" texture="grid" texrepeat="8 8"/></asset>'
        '<worldbody><light pos="0.5 -1 2" dir="-0.2 0.5 -1"/>'
        '<geom name="table" type="plane" size="1.5 1.5 0.01" material="grid" contype="0" conaffinity="0"/>'
        + "".join(body) + "".join(reversed(close)) +
        f"</worldbody><actuator>{actuators}</actuator></mujoco>"
    )


def simulate(robot, trajectories, *, duration: float = 5.0, video=None, fps: int = 25, size=(480, 360)):
    """Play trajectories (G, 14, 7) from home. Returns final tool positions (G, 3), the largest joint tracking
    error (rad) and, with ``video``, writes a GIF (or MP4 where ffmpeg exists) of all trajectories."""
    os.environ.setdefault("MUJOCO_GL", "egl")  # headless; read when mujoco is first imported
    import mujoco

    trajectories = np.asarray(trajectories, dtype=float)
    model = mujoco.MjModel.from_xml_string(mjcf(robot))
    data = mujoco.MjData(model)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tool")
    frames, finals, worst = [], [], 0.0
    renderer = None
    if video is not None:
        renderer = mujoco.Renderer(model, size[1], size[0])
        cam = mujoco.MjvCamera()
        cam.lookat[:] = robot.base_xyz + np.array([0.35, 0.0, 0.3])
        cam.distance, cam.azimuth, cam.elevation = 1.8, 135.0, -20.0
    settle = 0.5
    n_steps = int(round((duration + settle) / TIMESTEP))
    frame_every = max(1, int(round(1.0 / (fps * TIMESTEP))))
    for traj in trajectories:
        path = np.concatenate([robot.home[None], traj])
        t_cmd = np.linspace(0.0, duration, len(path))
        mujoco.mj_resetData(model, data)
        data.qpos[:] = robot.home
        mujoco.mj_forward(model, data)
        for k in range(n_steps):
            t = min(k * TIMESTEP, duration)
            target = np.array([np.interp(t, t_cmd, path[:, j]) for j in range(7)])
            data.ctrl[:] = target
            mujoco.mj_step(model, data)
            worst = max(worst, float(np.abs(data.qpos - target).max())) if k * TIMESTEP > duration else worst
            if renderer is not None and k % frame_every == 0:
                renderer.update_scene(data, cam)
                frames.append(renderer.render().copy())
        finals.append(data.site_xpos[site].copy())
    if renderer is not None:
        write_video(video, frames, fps)
    return np.array(finals), worst


def write_video(path, frames, fps: int) -> None:
    import shutil
    from pathlib import Path

    from armfleet.io import atomic_write_bytes

    path = Path(path)
    if path.suffix.lower() == ".gif":
        import io

        from PIL import Image

        images = [Image.fromarray(f) for f in frames]
        buf = io.BytesIO()
        images[0].save(buf, format="GIF", save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
        atomic_write_bytes(path, buf.getvalue())
    elif path.suffix.lower() == ".mp4":
        if shutil.which("ffmpeg") is None:
            raise ConfigError("writing .mp4 needs ffmpeg on PATH (apt-get install ffmpeg): or write a .gif")
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.animation as animation
        import matplotlib.pyplot as plt

        fig = plt.figure(figsize=(frames[0].shape[1] / 100, frames[0].shape[0] / 100), dpi=100)
        ax = fig.add_axes([0, 0, 1, 1])
        ax.axis("off")
        im = ax.imshow(frames[0])
        tmp = path.with_name(f".{path.name}.tmp.mp4")
        anim = animation.FuncAnimation(fig, lambda f: [im.set_data(f)], frames=frames)
        anim.save(tmp, writer=animation.FFMpegWriter(fps=fps))
        plt.close(fig)
        tmp.replace(path)
    else:
        raise ConfigError(f"unknown video format {path.suffix!r}: use .gif or .mp4")
    import io as _io

    from PIL import Image

    still = _io.BytesIO()
    Image.fromarray(frames[len(frames) // 2]).save(still, format="PNG")
    atomic_write_bytes(path.with_suffix(".png"), still.getvalue())
