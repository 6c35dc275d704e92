"""Calibration: fit the virtual Rider to a real robot's recordings (system identification).

* :mod:`.excitation` -- the fixed excitation sequence and the loop that drives it.
* :mod:`.recordings` -- excitation recordings: made on a robot, read back, checked.
* :mod:`.replay` -- a recording's set-points replayed through the virtual Rider.
* :mod:`.fitting` -- the least-squares fit and its 95 % intervals (needs scipy).
* :mod:`.fit_file` -- ``fit.json``: what environments and ``xgo-gym serve`` read.

Importing this package is cheap; :mod:`.fitting` imports scipy.
"""
