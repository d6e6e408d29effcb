"""The Viser 3-D view: draws ``SceneSnapshot``s; imports Viser and ``backend.types`` only.

``backend.view3d.snapshot`` holds the snapshot types (no Viser import);
``backend.view3d.scene`` starts the Viser server and draws.
"""

from backend.view3d.snapshot import ArmGeom, GazeCursor, SceneObject, SceneSnapshot, arm_geoms_from_metres

__all__ = ["ArmGeom", "GazeCursor", "SceneObject", "SceneSnapshot", "arm_geoms_from_metres"]
