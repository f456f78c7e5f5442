"""The viser 3D scenes: the ONLY package importing viser. :class:`SceneController` owns the live scene's viser
server (bound to 127.0.0.1) and a thread that draws the store's latest state into it; :class:`ReviewScene`
owns the flight review's (one flight of the library, posed at the review's cursor time). ``model`` draws what
both show (ground, vehicle model and ghost, tracks), ``camera`` moves the clients' cameras, ``frames``
converts our NED/FRD conventions to viser's z-up ENU world."""

from backend.scene.controller import SceneController

__all__ = ["SceneController"]
