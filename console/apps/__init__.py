"""The command-line applications (``usv-console …``, :mod:`console.cli`) built on the layers:

* :mod:`.runner` — ``run``: one scenario headless in simulated time
* :mod:`.hardware_run` — ``run --backend hardware``: a scenario on the devices
* :mod:`.server` — ``usv-console`` itself: the console's web server and runtime
* :mod:`.suite`, :mod:`.sweep` — batches of runs, summaries
* :mod:`.bench` — ``bench``: speed targets side by side
* :mod:`.slam_offline` — ``slam``: the SLAM on a recorded laser log
"""
