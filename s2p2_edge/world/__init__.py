"""A deterministic synthetic world for a wheelchair's RGB-D camera.

* :mod:`.shapes`: the parts of a world (floor regions, boxes, cylinders);
* :mod:`.scene`: the world model, collision queries, occupancy grids and the
  per-frame ground truth;
* :mod:`.scenes`: seeded generators (indoor_room, corridor, plaza, sidewalk);
* :mod:`.render`: the vectorised ray-casting renderer (image, depth, label);
* :mod:`.noise`: depth, colour and segmentation-label noise models;
* :mod:`.motion`: smooth collision-free pose sequences;
* :mod:`.textures`: procedural surface patterns.
"""

from .motion import DriveParams, free_run, wander
from .noise import DepthNoise, ImageNoise, LabelNoise, perturb_labels
from .render import Lighting, Renderer, RenderSettings, Rendering, world_to_camera
from .scene import World, WorldMap, WorldTruth
from .shapes import Box, Cylinder, FloorRegion
from .scenes import SCENE_KINDS, make_scene

__all__ = [
    "Box",
    "Cylinder",
    "DepthNoise",
    "DriveParams",
    "FloorRegion",
    "ImageNoise",
    "LabelNoise",
    "Lighting",
    "Renderer",
    "RenderSettings",
    "Rendering",
    "SCENE_KINDS",
    "World",
    "WorldMap",
    "WorldTruth",
    "free_run",
    "make_scene",
    "perturb_labels",
    "wander",
    "world_to_camera",
]
