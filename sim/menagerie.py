"""Whether a MuJoCo Menagerie robot can be had offline (``MENAGERIE_ROOT`` or the package's cache).

``mujoco-menagerie`` downloads a robot's files on first use, which fails without internet;
this only looks, it never starts a download.
"""

from __future__ import annotations


def available_offline(robot_name: str) -> bool:
    """True when ``MENAGERIE_ROOT`` holds the robot's folder or the cache already has it; False
    when the package is missing or does not know the robot."""
    try:
        import mujoco_menagerie
    except ImportError:
        return False
    try:
        robot = mujoco_menagerie.get(robot_name)
        cache = mujoco_menagerie.Cache()
    except Exception:  # a broken registry means "not available"
        return False
    if cache.root is not None:
        return (cache.root / robot.name).is_dir()
    return bool(cache.is_cached(robot))
