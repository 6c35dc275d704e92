"""The virtual Rider: a MuJoCo model of the robot and an emulation of its driver board.

* :mod:`.model` -- loading the scenes in ``models/``.
* :mod:`.physics` -- the model's sensors and actuators, by name.
* :mod:`.controller` -- the firmware's LQR balance controller.
* :mod:`.motions` -- built-in actions and periodic motions.
* :mod:`.virtual_rider` -- the emulated driver board over the physics.
* :mod:`.server` -- the virtual Rider on a pty (``xgo-gym serve``).

Importing this package is cheap; the modules above import MuJoCo.
"""

#: The scenes of ``models/``: a flat floor, a 5 degree ramp, rough ground.
SCENES = ("flat", "slope", "rough")
