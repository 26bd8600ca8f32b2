"""Scenes: the Scene type, loaders of real layouts (DTU/IDR, COLMAP) and the synthetic benchmark."""

from scenes.scene import Scene, View
from scenes.load import load_scene

__all__ = ["Scene", "View", "load_scene"]
