"""Scenes: the Scene type, loaders of real layouts (DTU/IDR, COLMAP) and the synthetic benchmark."""

from scenes.scene import Scene, View

__all__ = ["Scene", "View"]
