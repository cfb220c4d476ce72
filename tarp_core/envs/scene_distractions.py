"""Distracting Control's camera and colour axes for a MuJoCo scene, at one difficulty scale.

`SceneDistractions(model, camera, scale, ...)` is what a suite env (dmc, metaworld) attaches to its
`PixelObservation` when the distractor spec names a difficulty (`images@hard`, distractors.py):

- colour: once per episode every material's RGB (`model.mat_rgba`), and the RGB of visible geoms that
  have no material (`model.geom_rgba`; Meta-World's robot is drawn that way), is drawn uniformly in
  [original - max_delta, original + max_delta], clipped to [0, 1]: the agent's and the floor's
  colours shift, the shift holds for the episode (Distracting Control's static colour,
  `step_std = 0`). A material that is colour-keyed (Meta-World's floor under a video) is left alone.
  Editing model colours costs nothing per step: MuJoCo reads them when it builds the scene, and no
  texture is uploaded again.
- camera: at each reset a random pose within the scale's range around the camera's own pose
  (azimuth, elevation, distance and roll), then per control step a smooth random walk of the
  camera's velocity inside that range (Distracting Control's dynamic camera). The pose is written
  into `data.cam_xpos` / `data.cam_xmat` right before the scene is drawn, as Distracting Control does;
  MuJoCo recomputes both at the next physics step, so the physics never sees it.

The ranges are Distracting Control's (google-research/google-research, distracting_control):
`suite_utils.get_camera_kwargs(domain, scale, dynamic=True)`: vertical, horizontal and roll delta
pi/2 * scale, velocity std 0.1 * scale and max 0.4 * scale (both times radius / 4), roll velocity std
pi/300 * scale and max pi/50 * scale, zoom in up to 0.5 * scale and out up to 1.5 * scale of the
radius, and the walker's `limit_to_upper_quadrant`; `get_color_kwargs(scale, dynamic=False)`:
max_delta = scale; `DIFFICULTY_SCALE` easy 0.1, medium 0.2, hard 0.3. The camera's motion follows
`camera.DistractingCameraEnv._apply` (velocity random walk in Cartesian space, clipped back into the
spherical range). Two differences: a camera that tracks the centre of mass (the walker's) orbits
that centre, as there; a fixed camera (Meta-World's corner camera) orbits the point it looks at
rather than the world origin, which in Meta-World is not the scene's centre. And the camera's own
roll (the corner camera's is upside down) is kept under the random roll.

All draws come from the generator `reset(rng)` is given (PixelObservation derives it from the env's
seeded generator), so a seeded reset and the same actions give the same frames.
"""

from __future__ import annotations

from typing import Iterable, Optional

import numpy as np

from tarp_core.errors import BadInput


def camera_ranges(scale: float) -> dict:
    """Distracting Control's dynamic camera ranges at `scale` (suite_utils.get_camera_kwargs)."""
    return dict(vertical_delta=np.pi / 2 * scale, horizontal_delta=np.pi / 2 * scale, roll_delta=np.pi / 2 * scale,
                vel_std=0.1 * scale, max_vel=0.4 * scale, roll_std=np.pi / 300 * scale,
                max_roll_vel=np.pi / 50 * scale, max_zoom_in=0.5 * scale, max_zoom_out=1.5 * scale)


def colour_max_delta(scale: float) -> float:
    """Distracting Control's colour range at `scale` (suite_utils.get_color_kwargs: max_delta = scale)."""
    return float(scale)


def _to_sphere(v: np.ndarray) -> np.ndarray:
    """(radius, azimuth, polar angle from +z) of a Cartesian vector."""
    return np.array([np.sqrt(v @ v), np.arctan2(v[1], v[0]), np.arctan2(np.hypot(v[0], v[1]), v[2])])


def _to_cartesian(r: float, azimuth: float, polar: float) -> np.ndarray:
    s = np.sin(polar)
    return r * np.array([s * np.cos(azimuth), s * np.sin(azimuth), np.cos(polar)])


def look_at(position: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(3, 3) camera-to-world rotation of a MuJoCo camera (looking down its -z, +y up) at `position`
    looking at `target`, with world +z up (no roll)."""
    back = position - target
    back = back / np.linalg.norm(back)
    right = np.cross(np.array([0.0, 0.0, 1.0]), back)
    norm = np.linalg.norm(right)
    right = np.array([1.0, 0.0, 0.0]) if norm < 1e-9 else right / norm  # straight down: any right will do
    return np.stack([right, np.cross(back, right), back], axis=1)


def _roll(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _quat_to_mat(quat) -> np.ndarray:
    import mujoco

    out = np.empty(9)
    mujoco.mju_quat2Mat(out, np.asarray(quat, np.float64))
    return out.reshape(3, 3)


class SceneDistractions:
    """Camera motion and colour shifts of one MuJoCo model at difficulty `scale` (see the module doc).

    `camera`: the camera's name or id; it must be fixed in the world or track the centre of mass.
    `substeps`: control steps per agent step (the camera moves once per control step, as in
    Distracting Control). `upper_quadrant`: Distracting Control's `limit_to_upper_quadrant` (the
    camera stays above the scene and in front of it); Meta-World keeps only the "above" half
    (`above_only`). `skip_materials`: material ids never recoloured (colour-keyed ones).
    """

    def __init__(self, model, camera, scale: float, substeps: int = 1, upper_quadrant: bool = False,
                 above_only: bool = False, skip_materials: Iterable[int] = ()):
        import mujoco

        if not 0.0 < scale <= 1.0:
            raise BadInput(f"distractor difficulty {scale} must lie in (0, 1] for camera and colour distractions")
        self.model = model
        self.scale = float(scale)
        self.substeps = max(1, int(substeps))
        self.camera = model.camera(camera).id if isinstance(camera, str) else int(camera)
        self.ranges = camera_ranges(self.scale)
        self.max_delta = colour_max_delta(self.scale)

        # colour: originals kept once; the materials and material-less visible geoms that shift
        skip = set(int(m) for m in skip_materials)
        self.materials = np.array([m for m in range(model.nmat) if m not in skip], np.int64)
        self.geoms = np.flatnonzero((model.geom_matid < 0) & (model.geom_group < 3) & (model.geom_rgba[:, 3] > 0))
        self._mat_rgb = model.mat_rgba[self.materials, :3].copy()
        self._geom_rgb = model.geom_rgba[self.geoms, :3].copy()

        # camera: its own pose, as an offset from the centre it orbits and a point it looks at
        mode = int(model.cam_mode[self.camera])
        body = int(model.cam_bodyid[self.camera])
        if mode == mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM:
            self._root = int(model.body_rootid[body])  # MuJoCo: cam_xpos = subtree_com[root] + cam_pos0
            offset = np.array(model.cam_pos0[self.camera], np.float64)
            base = np.array(model.cam_mat0[self.camera], np.float64).reshape(3, 3)
            self._centre = None
            self._target = offset + base @ np.array([0.0, 0.0, -np.linalg.norm(offset)])
        elif mode == mujoco.mjtCamLight.mjCAMLIGHT_FIXED and body == 0:
            self._root = None
            position = np.array(model.cam_pos[self.camera], np.float64)
            base = _quat_to_mat(model.cam_quat[self.camera])
            distance = np.linalg.norm(position - np.asarray(model.stat.center))  # about the scene's distance
            self._centre = position + base @ np.array([0.0, 0.0, -distance])
            offset, self._target = position - self._centre, np.zeros(3)
        else:
            raise BadInput(f"camera {camera!r} neither is fixed in the world nor tracks the centre of mass; "
                           "camera distractions support those two")
        self._keep = look_at(offset, self._target).T @ base  # the camera's own roll about its view axis
        r, azimuth, polar = _to_sphere(offset)
        g = self.ranges
        self._azimuth0 = azimuth
        self._lo = np.array([max(r * (1 - g["max_zoom_in"]), 0.0), azimuth - g["horizontal_delta"],
                             polar - g["vertical_delta"]])
        self._hi = np.array([r * (1 + g["max_zoom_out"]), azimuth + g["horizontal_delta"], polar + g["vertical_delta"]])
        if upper_quadrant or above_only:  # a centred camera has polar angle pi/2
            self._lo[2], self._hi[2] = max(self._lo[2], 0.0), min(self._hi[2], np.pi / 2)
        if upper_quadrant:  # a camera in front of the scene has azimuth -pi/2
            self._lo[1], self._hi[1] = max(self._lo[1], -np.pi), min(self._hi[1], 0.0)
        self._vel_scaling = r / 4.0  # Distracting Control: velocities are scaled by the radius / 4
        self._rng: Optional[np.random.Generator] = None
        self.sphere = self.velocity = None
        self.roll = self.roll_velocity = 0.0
        self.colours = None

    # -- per episode ---------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator) -> None:
        """Draw the episode's colours (applied to the model now) and camera pose and velocity."""
        self._rng = rng
        d = self.max_delta
        lo, hi = np.clip(self._mat_rgb - d, 0, 1), np.clip(self._mat_rgb + d, 0, 1)
        mat_rgb = lo + rng.uniform(size=lo.shape) * (hi - lo)
        glo, ghi = np.clip(self._geom_rgb - d, 0, 1), np.clip(self._geom_rgb + d, 0, 1)
        geom_rgb = glo + rng.uniform(size=glo.shape) * (ghi - glo)
        self.model.mat_rgba[self.materials, :3] = mat_rgb
        self.model.geom_rgba[self.geoms, :3] = geom_rgb
        self.colours = (mat_rgb, geom_rgb)

        g = self.ranges
        self.sphere = rng.uniform(self._lo, self._hi)
        self.roll = float(rng.uniform(-g["roll_delta"], g["roll_delta"]))
        direction = rng.standard_normal(3)
        self.velocity = direction / np.linalg.norm(direction) * rng.uniform(0.0, g["max_vel"])
        self.roll_velocity = float(rng.uniform(-g["max_roll_vel"], g["max_roll_vel"]))
        self._move()  # Distracting Control moves the camera once at the reset too

    def step(self) -> None:
        """One agent step: the camera moves once per control step."""
        for _ in range(self.substeps):
            self._move()

    def _move(self) -> None:
        g, rng = self.ranges, self._rng
        self.velocity = self.velocity + rng.standard_normal(3) * g["vel_std"] * self._vel_scaling
        self.roll_velocity += float(rng.standard_normal()) * g["roll_std"]
        top = g["max_vel"] * self._vel_scaling
        speed = np.linalg.norm(self.velocity)
        if speed > top:
            self.velocity = self.velocity * (top / speed)
        self.roll_velocity = float(np.clip(self.roll_velocity, -g["max_roll_vel"], g["max_roll_vel"]))
        here = _to_cartesian(*self.sphere)
        moved = _to_sphere(here + self.velocity)
        moved[1] = self._azimuth0 + (moved[1] - self._azimuth0 + np.pi) % (2 * np.pi) - np.pi  # no wrap at +-pi
        moved = np.clip(moved, self._lo, self._hi)
        self.velocity = _to_cartesian(*moved) - here
        self.sphere = moved
        roll = float(np.clip(self.roll + self.roll_velocity, -g["roll_delta"], g["roll_delta"]))
        self.roll_velocity, self.roll = roll - self.roll, roll

    # -- per frame -----------------------------------------------------------------------------
    def pose(self, data) -> tuple:
        """(position (3,), camera-to-world rotation (3, 3)) of the camera now."""
        centre = self._centre if self._root is None else np.asarray(data.subtree_com[self._root], np.float64)
        position = centre + _to_cartesian(*self.sphere)
        rotation = look_at(position, centre + self._target) @ self._keep @ _roll(self.roll)
        return position, rotation

    def apply(self, data) -> None:
        """Put the camera where this step has it; call right before the scene is drawn."""
        if self.sphere is None:
            raise RuntimeError("call reset(rng) before apply(data)")
        position, rotation = self.pose(data)
        data.cam_xpos[self.camera] = position
        data.cam_xmat[self.camera] = rotation.ravel()
