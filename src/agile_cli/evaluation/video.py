"""`agile evaluate --video`: GIF clips of evaluation episodes, rendered offscreen.

MuJoCo chooses its OpenGL backend once, when `mujoco` is first imported, from the
MUJOCO_GL variable; the evaluation has long imported it by the time clips are wanted.
So `render_clips` saves the clips' states to a file and renders them in a fresh Python
process (`python -m agile_cli.evaluation.video CLIPS OUT`), trying EGL first and OSMesa
second. A backend that is missing, or crashes, fails only that child process; if none
works the caller gets the reason and no clips, never an exception. The GIFs are written
with Pillow (a matplotlib dependency, so always present); MP4 would need ffmpeg, which
this project does not require.

Rendering: the model is rebuilt from the episode's terrain name and seed, the ground
gets a 1 m checker texture (the project's model has none, and motion over a uniform
floor is invisible), the collision geoms (group 3, the only geoms of the model) are
shown, and a camera tracks the trunk. The recorded qpos is the simulated one, wrapped
into the periodic terrain tile, so the ground under the robot is the one it walked on.
Markers (the rope's pull point) are drawn as a red ball joined to the trunk by a line.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the rendering child process imports only numpy, mujoco and Pillow
    from agile_cli.evaluation.rollout import EpisodeLog

GL_BACKENDS = ("egl", "osmesa")
WIDTH, HEIGHT = 320, 240
FRAME_STRIDE = 2  # control steps per frame: 25 frames/s at the 50 Hz control rate
MAX_CLIP_S = 8.0  # longer episodes are cut (software rendering takes ~50 ms a frame)
CAMERA_DISTANCE, CAMERA_AZIMUTH, CAMERA_ELEVATION = 1.8, 135.0, -20.0
RENDER_TIMEOUT_S = 600


@dataclass
class VideoResult:
    backend: str | None  # the MUJOCO_GL value that worked, None if none did
    files: list[Path] = field(default_factory=list)
    error: str | None = None  # why there are no clips


def clip_name(label: str) -> str:
    return label.replace("/", "__") + ".gif"


def render_clips(episodes: Sequence[EpisodeLog], out_dir: Path, backends: Sequence[str] = GL_BACKENDS) -> VideoResult:
    """Render one GIF per episode into `out_dir`, in a child process per backend tried."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    errors = []
    with tempfile.TemporaryDirectory() as tmp:
        clips = Path(tmp) / "clips.npz"
        _save_clips(clips, episodes)
        for backend in backends:
            env = {**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend}
            try:
                done = subprocess.run([sys.executable, "-m", "agile_cli.evaluation.video", str(clips), str(out_dir)],
                                      env=env, capture_output=True, text=True, timeout=RENDER_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                errors.append(f"{backend}: no result after {RENDER_TIMEOUT_S} s")
                continue
            if done.returncode == 0:
                return VideoResult(backend, [out_dir / name for name in json.loads(done.stdout.strip().splitlines()[-1])])
            last = (done.stderr.strip().splitlines() or [f"exit code {done.returncode}"])[-1]
            errors.append(f"{backend}: {last}")
    return VideoResult(None, [], "no offscreen OpenGL backend works (" + "; ".join(errors) + ")")


def _save_clips(path: Path, episodes: Sequence[EpisodeLog]) -> None:
    arrays: dict[str, np.ndarray] = {}
    meta = []
    for i, ep in enumerate(episodes):
        frames = slice(0, min(ep.steps, int(round(MAX_CLIP_S / ep.dt))), FRAME_STRIDE)
        arrays[f"qpos_{i}"] = ep.qpos[frames]
        # markers are recorded in true world coordinates; the render needs the wrapped ones
        wrapped = {name: p[frames] - np.pad(ep.xy_offset[frames], ((0, 0), (0, 1))) for name, p in ep.markers.items()}
        for name, points in wrapped.items():
            arrays[f"marker_{i}_{name}"] = points
        meta.append({"name": clip_name(ep.label), "terrain": ep.terrain, "terrain_seed": ep.terrain_seed,
                     "frame_s": ep.dt * FRAME_STRIDE, "markers": list(wrapped)})
    np.savez(path, meta=np.array(json.dumps(meta)), **arrays)


# ------------------------------------------------------------------ the child process
def _render_model(terrain: str, terrain_seed: int):
    """The A1 on its terrain, with a checkered ground, a coloured trunk and a light."""
    import mujoco

    from agile_cli.env.terrain import make_ground
    from agile_cli.robot import a1

    ground = make_ground(terrain, terrain_seed)
    spec = mujoco.MjSpec.from_string(a1.build_a1_xml(ground))
    spec.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                     width=512, height=512, rgb1=[0.35, 0.4, 0.45], rgb2=[0.55, 0.6, 0.65],
                     mark=mujoco.mjtMark.mjMARK_EDGE, markrgb=[0.9, 0.9, 0.9])
    material = spec.add_material(name="grid", texrepeat=[1, 1], texuniform=True)
    material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "grid"
    for geom in spec.geoms:
        if geom.conaffinity == 1:  # the ground geoms
            geom.material = "grid"
        elif geom.name == "trunk":
            geom.rgba = [0.95, 0.55, 0.15, 1.0]
        else:
            geom.rgba = [0.75, 0.75, 0.8, 1.0]
    light = spec.worldbody.add_light()
    light.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    light.dir = [0.3, 0.3, -1.0]
    light.diffuse = [0.8, 0.8, 0.8]
    return spec.compile()


def _draw_marker(scene, point: np.ndarray, trunk: np.ndarray) -> None:
    import mujoco

    if scene.ngeom + 2 > scene.maxgeom:
        return
    ball = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(ball, mujoco.mjtGeom.mjGEOM_SPHERE, np.array([0.04, 0.0, 0.0]), point, np.eye(3).ravel(),
                        np.array([0.9, 0.1, 0.1, 1.0], dtype=np.float32))
    rope = scene.geoms[scene.ngeom + 1]
    mujoco.mjv_initGeom(rope, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3), np.eye(3).ravel(),
                        np.array([0.9, 0.1, 0.1, 1.0], dtype=np.float32))
    mujoco.mjv_connector(rope, mujoco.mjtGeom.mjGEOM_LINE, 3.0, trunk, point)
    scene.ngeom += 2


def _render_all(clips_path: Path, out_dir: Path) -> list[str]:
    import mujoco
    from PIL import Image

    data_file = np.load(clips_path)
    written = []
    for i, clip in enumerate(json.loads(str(data_file["meta"]))):
        model = _render_model(clip["terrain"], clip["terrain_seed"])
        data = mujoco.MjData(model)
        camera = mujoco.MjvCamera()
        camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        camera.trackbodyid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "trunk")
        camera.distance, camera.azimuth, camera.elevation = CAMERA_DISTANCE, CAMERA_AZIMUTH, CAMERA_ELEVATION
        option = mujoco.MjvOption()
        option.geomgroup[3] = 1  # the model's geoms are all collision geoms, group 3
        markers = [data_file[f"marker_{i}_{name}"] for name in clip["markers"]]
        frames = []
        # room for every ground box (the rough terrain has 10,000) besides the robot and markers
        with mujoco.Renderer(model, HEIGHT, WIDTH, max_geom=model.ngeom + 100) as renderer:
            for k, qpos in enumerate(data_file[f"qpos_{i}"]):
                data.qpos[:] = qpos
                mujoco.mj_forward(model, data)
                renderer.update_scene(data, camera, option)
                for points in markers:
                    _draw_marker(renderer.scene, points[k], data.qpos[:3].copy())
                frames.append(Image.fromarray(renderer.render()))
        if frames:
            frames[0].save(out_dir / clip["name"], save_all=True, append_images=frames[1:],
                           duration=int(round(clip["frame_s"] * 1000)), loop=0)
            written.append(clip["name"])
    return written


if __name__ == "__main__":
    print(json.dumps(_render_all(Path(sys.argv[1]), Path(sys.argv[2]))))
