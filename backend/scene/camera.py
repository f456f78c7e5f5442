"""Cameras of a viser scene's clients: following a target, or framing a region.

:class:`CameraFollow` (the live scene's "Follow vehicle", the review scene's too): every client's camera
looks at the target and moves with it. A client seen for the first time is placed ``offset`` from the target;
later calls keep the viewing offset (camera position minus look-at point) the client last reported, so a
user's orbit or zoom stays. The camera is set absolutely each time, never moved by a delta: a client reports
its camera late, and deltas added to a stale position would leave the camera further and further behind a
moving target.
"""

from __future__ import annotations

import numpy as np
import viser

FloatArray = np.ndarray

CAMERA_OFFSET_ENU = np.array([-4.5, -4.5, 3.0])  # m, a new client's camera from the vehicle (7.0 m away)


def aim(client: viser.ClientHandle, position: FloatArray, look_at: FloatArray) -> None:
    """Put ``client``'s camera at ``position`` looking at ``look_at`` (ENU m), in one update."""
    camera = client.camera
    with client.atomic():
        camera.position = np.asarray(position, dtype=np.float64)  # viser shifts look_at with the position ...
        camera.look_at = np.asarray(look_at, dtype=np.float64)  # ... so the look-at point is set after it


class CameraFollow:
    """Every client's camera looks at a target (module docstring). Not thread-safe: call from one thread (or
    under one lock)."""

    def __init__(self, server: viser.ViserServer, offset: FloatArray = CAMERA_OFFSET_ENU) -> None:
        self.server = server
        self.offset = np.asarray(offset, dtype=np.float64)
        self._placed: set[int] = set()  # client ids whose camera has been put behind the target

    def forget(self) -> None:
        """Place every client afresh at the next :meth:`follow` (``offset`` from the target)."""
        self._placed.clear()

    def follow(self, target: FloatArray) -> None:
        """Every client's camera looks at ``target`` (ENU m) from its viewing offset."""
        target = np.asarray(target, dtype=np.float64)
        clients = self.server.get_clients()
        self._placed &= set(clients)  # forget clients that left
        for client_id, client in clients.items():
            camera = client.camera
            if client_id in self._placed:
                offset = np.asarray(camera.position) - np.asarray(camera.look_at)
            else:
                offset = self.offset
            aim(client, target + offset, target)
            self._placed.add(client_id)
