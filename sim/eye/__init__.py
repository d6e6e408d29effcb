"""The bionic eye of paper 002 in MuJoCo: a tracked mobile base on a bumpy course, an IMU on the
base, the 3-DOF eye with its camera, and a person-like target walking ahead.

``model`` builds the MJCF (terrain, obstacles, base, eye, target) from ``EyeSceneParams``;
``world`` steps it in simulated time and buffers what the devices hand out; ``devices`` wraps it
behind ``backend.devices.EyeDevice``, ``EyeCamera`` and ``ImuSource``.
"""
