"""Hybrid drive cycles on the bench (SPEC 22; thesis appendices F and G).

``params.py`` the parameters (``[hybrid]``, ``[vehicle]``, ``[cycle]``), ``cycle.py`` the drive
cycles, ``line.py`` the ICE's best-efficiency line from the engine's own map, ``model.py`` the
part ``hybrid`` (vehicle, driver, eq. 2 power distribution, machines, battery), ``bench_parts.py``
the brake and throttle command of a cycle bench, ``report.py`` the run's figures and plot.
"""
