"""The evaluation suite as library code: scenario families, physical metrics and their statistics,
reports, the hardware-evaluation loop, and run folders. ``train/evaluate.py`` is its command line.

* :mod:`.suite` -- versioned scenario families, the reference controllers, episodes and their metrics.
* :mod:`.verdicts` -- the deployment criteria of each task, and where a policy wins.
* :mod:`.statistics` -- Wilson and normal 95 % intervals.
* :mod:`.reports` -- the markdown table, results JSON and plots.
* :mod:`.hardware_run` -- episodes on a robot: preflight, confirmation, caps, watchdog, recordings.
* :mod:`.fidelity` -- the virtual Rider's fidelity figures, through the real client path.
* :mod:`xgo_gym.runs` -- run folders written by ``train/train.py`` (config, model, normalization).
"""
