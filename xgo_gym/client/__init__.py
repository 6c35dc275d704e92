"""The parts of the Rider client, one job each; :class:`xgo_gym.rider.Rider` is all of them.

* :mod:`.wire` -- registers, writes, reads (checked and retried), the receive loop.
* :mod:`.named` -- set-points, commands and readings by name, in SI units, with the safety caps.
* :mod:`.feedback_sources` -- the stream, polled registers or either; the 20 ms grid.
* :mod:`.diagnosis` -- what the robot answers, and why nothing usable has come.
"""
