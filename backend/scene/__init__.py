"""The viser 3D scene: the ONLY package importing viser. :class:`SceneController` owns a viser server
(bound to 127.0.0.1) and a thread that draws the store's latest state into it; ``frames`` converts our
NED/FRD conventions to viser's z-up ENU world."""

from backend.scene.controller import SceneController

__all__ = ["SceneController"]
