"""XCP measurement and calibration of the running bench (SPEC 23; ASAM MCD-1 XCP 1.x).

* :mod:`bench.xcp.protocol`: command and error codes, packet helpers;
* :mod:`bench.xcp.slave`: the slave (commands, calibration pages, dynamic DAQ);
* :mod:`bench.xcp.memory`: the address space (measurements, characteristics, info);
* :mod:`bench.xcp.calibration`: the calibratable parameters and how a value reaches the step;
* :mod:`bench.xcp.transport`: XCP on UDP; :mod:`bench.xcp.can`: XCP on CAN (the ``--can`` bus);
* :mod:`bench.xcp.a2l`: the A2L generator (``bench xcp a2l``);
* :mod:`bench.xcp.seedkey`: seed & key plug-ins;
* :mod:`bench.xcp.record`: the calibration record (MDF4 group, run.json) and its replay;
* :mod:`bench.xcp.server`: what ``bench run --xcp`` adds to a run.

No compiled code here (bench._jit.NOT_COMPILED).
"""
