"""Offline review (SPEC 12): load run folders, MDF4 files and foreign CSV logs into one
:class:`~bench.review.logs.Log`, summarise them, plot them, write Rerun recordings.

``PANELS`` is the one panel layout shared by the Rerun blueprint (``bench.rerun_sink``)
and the PNG plots (``bench.review.plots``): each panel is ``(title, views)``, each view
``(name, signal names)``; a view whose signals are all absent from a log is left out. It and
the plot labels live beside the signal catalogue (``bench.signals``), where the Rerun sink (an
I/O module, below the review tools) reads them too; they are re-exported here.
"""

from __future__ import annotations
from bench import signals as catalogue  # (BY_NAME read at each call: a test or plug-in may add signals)

from bench.signals import (  # noqa: F401  (re-exported: the review's panel layout and labels)
    LABELS,
    LAMBDA_SIGNALS,
    LOOP_SPEED,
    LOOP_TORQUES,
    PANELS,
    loop_torque,
    present_panels,
    signal_label,
)
