"""A top-down drawing of a highway-env scene at the agent's image size, with a colour-keyable off-road.

highway-env's own viewer paints road and off-road the same grey (100, 100, 100), computes every
lane's ground polygon anew per frame (4-6 ms) and, once `render()` has been called, renders every
simulation substep too. This module does not use that viewer. Per road network it draws, once, a
static map: the background (the distractor key colour, or a flat off-road colour without
distractors), each lane's ground polygon in highway-env's grey, and the lane markings in white.
A frame is a crop of that map around the ego car plus the vehicles drawn on top as rotated
rectangles, so the per-frame cost is one blit and a few small polygons.

Nothing is antialiased, so every off-road pixel not covered by a vehicle is exactly the
background colour and `distractors.composite` replaces exactly the off-road area.
The view is world-aligned (as highway-env's), centred on the ego car, `VIEW_METRES` across.
"""

from __future__ import annotations

import os
from typing import Dict, Iterable, Tuple

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import numpy as np  # noqa: E402
import pygame  # noqa: E402

ROAD_GREY = (100, 100, 100)      # highway-env's road colour
MARKING_WHITE = (255, 255, 255)
OFFROAD_COLOUR = (62, 110, 52)   # flat grass, shown where no distractor video is keyed in
OUTLINE = (40, 40, 40)
EGO_COLOUR = (50, 200, 0)        # highway-env's ego green, the same in every episode
VIEW_METRES = 64.0               # the width of the view: 2 pixels per metre at 128x128
STRIPE_SPACING = 4.33            # highway-env's lane markings (LaneGraphics) [m]
STRIPE_LENGTH = 3.0
SAMPLE_STEP = 0.5                # [m] between points along a lane edge
NONE, STRIPED, CONTINUOUS, CONTINUOUS_LINE = 0, 1, 2, 3  # highway_env.road.lane.LineType


def _lanes(network) -> Iterable:
    for tos in network.graph.values():
        for lanes in tos.values():
            yield from lanes


def _edge(lane, lateral: float, s: np.ndarray) -> np.ndarray:
    return np.array([lane.position(float(x), lateral) for x in s])


class RoadMap:
    """The static drawing of one road network at `scale` pixels per metre, with `margin` metres of
    background around the network's bounds (so any view of the road lies inside the map)."""

    def __init__(self, network, scale: float, background: Tuple[int, int, int], margin: float):
        self.scale = scale
        edges = []
        for lane in _lanes(network):
            s = np.linspace(0.0, lane.length, max(2, int(np.ceil(lane.length / SAMPLE_STEP)) + 1))
            half = lane.width_at(0.0) / 2
            edges.append((lane, s, _edge(lane, -half, s), _edge(lane, half, s)))
        points = np.concatenate([np.concatenate([left, right]) for _, _, left, right in edges])
        self.origin = points.min(0) - margin  # world position of pixel (0, 0)
        size = np.ceil((points.max(0) + margin - self.origin) * scale).astype(int)
        self.surface = pygame.Surface((int(size[0]), int(size[1])))
        self.surface.fill(background)
        for _, _, left, right in edges:
            pygame.draw.polygon(self.surface, ROAD_GREY, self.to_pixels(np.concatenate([left, right[::-1]])))
        width = max(int(0.3 * scale), 1)
        for lane, s, left, right in edges:
            for side, edge in ((0, left), (1, right)):
                self._marking(lane, lane.line_types[side], side, s, edge, width)

    def to_pixels(self, world: np.ndarray) -> np.ndarray:
        return np.round((np.asarray(world) - self.origin) * self.scale).astype(int)

    def _marking(self, lane, line_type, side, s, edge, width) -> None:
        if line_type in (CONTINUOUS, CONTINUOUS_LINE):
            pygame.draw.lines(self.surface, MARKING_WHITE, False, self.to_pixels(edge), width)
        elif line_type == STRIPED:
            lateral = (side - 0.5) * lane.width_at(0.0)
            for start in np.arange(0.0, lane.length, STRIPE_SPACING):
                end = min(start + STRIPE_LENGTH, lane.length)
                if end - start > 0.5 * STRIPE_LENGTH:
                    a, b = self.to_pixels([lane.position(start, lateral), lane.position(end, lateral)])
                    pygame.draw.line(self.surface, MARKING_WHITE, a, b, width)


# Maps are static: one per (road layout, scale, background) and process.
_MAPS: Dict[tuple, RoadMap] = {}


def road_map(layout: str, network, scale: float, background, margin: float) -> RoadMap:
    """The cached map of the road layout named `layout` (its geometry must not change)."""
    key = (layout, float(scale), tuple(background), float(margin))
    if key not in _MAPS:
        _MAPS[key] = RoadMap(network, scale, tuple(background), margin)
    return _MAPS[key]


def _lighten(colour, ratio=0.68):
    return tuple(min(int(c / ratio), 255) for c in colour)


class TopDownView:
    """Frames `(S, S, 3)` uint8 of a scene seen from above, centred on a world position."""

    def __init__(self, image_size: int, background, view_metres: float = VIEW_METRES):
        self.size = int(image_size)
        self.scale = self.size / view_metres
        self.background = tuple(background)
        self.surface = pygame.Surface((self.size, self.size))

    def render(self, layout: str, network, centre, vehicles, colours) -> np.ndarray:
        """Draw `vehicles` (highway-env objects with position, heading, LENGTH, WIDTH) in `colours`
        over the map of `network`, the view centred on `centre`."""
        rmap = road_map(layout, network, self.scale, self.background, margin=self.size / self.scale)
        corner = np.asarray(centre, float) - self.size / (2 * self.scale)
        offset = np.round((corner - rmap.origin) * self.scale).astype(int)
        view_origin = rmap.origin + offset / self.scale  # aligned with the map's pixels
        area = pygame.Rect(int(offset[0]), int(offset[1]), self.size, self.size)
        if not rmap.surface.get_rect().contains(area):
            self.surface.fill(self.background)
        self.surface.blit(rmap.surface, (0, 0), area=area)
        reach = self.size / self.scale / 2 + 5.0
        for vehicle, colour in zip(vehicles, colours):
            if np.abs(vehicle.position - np.asarray(centre)).max() > reach:
                continue
            self._vehicle(vehicle, colour, view_origin)
        pixels = pygame.surfarray.pixels3d(self.surface)  # (W, H, 3), no copy
        frame = np.ascontiguousarray(pixels.transpose(1, 0, 2))
        del pixels  # unlock the surface
        return frame

    def _vehicle(self, v, colour, view_origin) -> None:
        length, width = v.LENGTH, v.WIDTH
        c, s = np.cos(v.heading), np.sin(v.heading)
        rotation = np.array([[c, -s], [s, c]])

        def quad(x0, x1):
            local = np.array([[x0, -width / 2], [x0, width / 2], [x1, width / 2], [x1, -width / 2]])
            world = local @ rotation.T + v.position
            return np.round((world - view_origin) * self.scale).astype(int)

        body = quad(-length / 2, length / 2)
        pygame.draw.polygon(self.surface, colour, body)
        pygame.draw.polygon(self.surface, _lighten(colour), quad(length / 2 - 1.0, length / 2))  # the front
        pygame.draw.polygon(self.surface, OUTLINE, body, 1)
