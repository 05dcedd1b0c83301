"""Rendering episodes to video with MuJoCo's renderer (needs OpenGL: MUJOCO_GL=egl on a GPU
machine, osmesa on a CPU one) and imageio with ffmpeg (`pip install imageio[ffmpeg]`).

Every episode is replayed in MuJoCo's C engine from its actions: a scripted mode's, or those a
policy took in MJX (the C engine and MJX agree to a few hundredths of a millimetre on the
same inputs, `tests/test_mjx.py` and the GPU check in the README)."""

from __future__ import annotations

import numpy as np

from mjx_dlo import probes
from mjx_dlo.native import NativeSimulator


def replay_frames(stiffness: float, actions, q0, tcp0, pinned: bool, camera: str = "side",
                  size=(480, 640)) -> np.ndarray:
    """(steps, H, W, 3) uint8 frames, one per recorded step, of the episode that the physical
    actions (steps, 4) = [gripper, dx, dy, dz] drive from the start posture q0 / tcp0."""
    import mujoco

    from mjx_dlo.errors import RunError

    sim = NativeSimulator()
    try:
        renderer = mujoco.Renderer(sim.mj_model, *size)
    except Exception as e:  # no OpenGL context: MuJoCo raises several kinds
        raise RunError(f"rendering needs an OpenGL backend (MUJOCO_GL=egl or osmesa): {e}") from None
    data, ctl = sim.reset(stiffness, q0, tcp0, pinned)
    out = []
    for k, action in enumerate(actions):
        renderer.update_scene(data, camera=camera)
        out.append(renderer.render().copy())
        if k + 1 < len(actions):
            sim.control_step(data, ctl, stiffness, action)
    return np.stack(out)


def frames(mode_number: int, stiffness: float, camera: str = "side", size=(480, 640)) -> np.ndarray:
    """(81, H, W, 3) uint8 frames of a scripted episode of a mode."""
    plan = probes.plan(mode_number)
    return replay_frames(stiffness, plan["actions"], plan["q0"], plan["tcp0"], bool(plan["pinned"]), camera, size)


def write_video(frames_: np.ndarray, path: str, fps: int = 10) -> None:
    import imageio.v2 as imageio  # optional: the CLIs check for it before simulating

    imageio.mimwrite(path, list(frames_), fps=fps, format="FFMPEG")


def render_episode(mode_number: int, stiffness: float, path: str, fps: int = 10) -> None:
    write_video(frames(mode_number, stiffness), path, fps)
