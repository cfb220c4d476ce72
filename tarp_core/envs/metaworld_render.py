"""Fast, colour-keyed MuJoCo rendering for the metaworld suite: one `mujoco.Renderer` per env.

Why its own renderer: with several Meta-World envs in one process, gymnasium's `render()` returns
corrupted frames (DESIGN.md); a `mujoco.Renderer` per env owns its GL context and makes it current
on every render, so envs never share GL state.

Why these settings (measured, DESIGN.md): rendering speed is set by the visual options, not the
image size. No multisampling (`offsamples = 0`) and no shadows or reflections make a 64x64
Meta-World frame several times faster, and without multisampling the key colour's edge is exact.

The colour key: the floor plane under the table gets one flat material (rgba (1,0,1), emission 1,
specular 0, reflectance 0, no texture) and the skybox texture is painted the same colour, so both
render as exactly KEY_COLOUR whatever the lighting (emission saturates red and blue, nothing adds
green). This must happen before the renderer is created: its context uploads textures once.
"""

from __future__ import annotations

import atexit
import weakref

import numpy as np

FLOOR_GEOM = "floor"


def paint_skybox(model, colour) -> None:
    """Paint every skybox texture one flat colour (uploaded when the render context is made)."""
    import mujoco

    for i in range(model.ntex):
        if model.tex_type[i] != mujoco.mjtTexture.mjTEXTURE_SKYBOX:
            continue
        nch = model.tex_nchannel[i]
        adr, size = model.tex_adr[i], model.tex_width[i] * model.tex_height[i] * nch
        model.tex_data[adr:adr + size] = np.tile(np.array(colour[:nch], np.uint8), size // nch)


def floor_material(model, geom: str = FLOOR_GEOM) -> int:
    """The material id of the floor plane (-1: it has none)."""
    return int(model.geom_matid[model.geom(geom).id])


def key_floor(model, colour, geom: str = FLOOR_GEOM) -> None:
    """Give the floor plane's material one flat, unlit-looking key colour."""
    floor = model.geom(geom).id
    mat = floor_material(model, geom)
    rgba = np.array([c / 255.0 for c in colour] + [1.0])
    if mat < 0:  # no material: MuJoCo's default one would shade the colour; there is nothing to edit
        raise RuntimeError(f"the {geom!r} geom has no material; cannot colour-key it")
    sharing = [int(g) for g in np.flatnonzero(model.geom_matid == mat) if g != floor]
    if sharing:
        raise RuntimeError(f"the {geom!r} geom's material is shared by geoms {sharing}; keying it would key them too")
    model.mat_texid[mat] = -1
    model.mat_rgba[mat] = rgba
    model.mat_emission[mat] = 1.0
    model.mat_specular[mat] = 0.0
    model.mat_reflectance[mat] = 0.0


# Renderers not closed by env.close() must be closed before MuJoCo's own atexit hook terminates the
# EGL display; otherwise their __del__ prints EGLError tracebacks at interpreter exit. atexit runs
# hooks last-registered-first, and MuJoCo registers its hook when the first context is made, so ours
# is registered right after the first renderer exists. (tarp_core/envs/dmc.py does the same for its
# renderers; the two sets are closed by their own hooks.)
_LIVE_RENDERERS = weakref.WeakSet()
_exit_hook_registered = False


def _close_live_renderers() -> None:
    for renderer in list(_LIVE_RENDERERS):
        try:
            renderer.close()
        except Exception:  # the GL state is going away anyway; never print at exit
            pass
    _LIVE_RENDERERS.clear()


class KeyedRenderer:
    """One env's renderer: fast options, optional colour key, optional 180-degree turn of the frame.

    `render(data)` returns a fresh (size, size, 3) uint8 frame of camera `camera`.
    """

    def __init__(self, model, size: int, camera: str, key_colour=None, upside_down: bool = False):
        global _exit_hook_registered
        import mujoco

        model.vis.quality.offsamples = 0  # multisampling would blur the colour key's edge
        if key_colour is not None:
            key_floor(model, key_colour)
            paint_skybox(model, key_colour)
        self.camera = camera
        self.upside_down = upside_down
        self._renderer = mujoco.Renderer(model, size, size)
        _LIVE_RENDERERS.add(self._renderer)
        if not _exit_hook_registered:
            atexit.register(_close_live_renderers)
            _exit_hook_registered = True
        flags = self._renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        flags[mujoco.mjtRndFlag.mjRND_FOG] = 0  # fog would darken the key colour with distance
        flags[mujoco.mjtRndFlag.mjRND_HAZE] = 0  # haze would tint it near the horizon
        self._buffer = np.empty((size, size, 3), np.uint8)

    def render(self, data) -> np.ndarray:
        self._renderer.update_scene(data, camera=self.camera)
        self._renderer.render(out=self._buffer)
        if self.upside_down:
            return self._buffer[::-1, ::-1].copy()
        return self._buffer.copy()

    def close(self) -> None:
        if self._renderer is not None:
            _LIVE_RENDERERS.discard(self._renderer)
            self._renderer.close()
            self._renderer = None
