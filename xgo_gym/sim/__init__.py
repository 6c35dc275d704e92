"""The virtual Rider: a MuJoCo model of the robot and an emulation of its driver board.

* :mod:`.model` -- loading the scenes in ``models/``.
* :mod:`.physics` -- the model's sensors and actuators, by name.
* :mod:`.sensors` -- the IMU's noise and one tick's measurement.
* :mod:`.actuators` -- hub motors, leg servo bus, battery.
* :mod:`.controller` -- the firmware's LQR balance controller.
* :mod:`.motions` -- built-in actions and periodic motions.
* :mod:`.register_file` -- the board's side of the wire: frames, register memory, replies.
* :mod:`.virtual_rider` -- the emulated firmware: register handlers, its loops, the feedback stream.
* :mod:`.parameters` -- the robot's physical parameters by name (randomization, ``serve --set``, fits).
* :mod:`.fidelity` -- the virtual Rider's fidelity figures.
* :mod:`.server` -- the virtual Rider on a pty (``xgo-gym serve``).

Importing this package is cheap; the modules above import MuJoCo.
"""

#: The scenes of ``models/``: a flat floor, a 5 degree ramp, rough ground.
SCENES = ("flat", "slope", "rough")
