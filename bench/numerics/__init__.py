"""Shared numerics of the bench's parts: each piece has one implementation, here.

* :mod:`~bench.numerics.delay` -- variable delay line on a monotone coordinate (plug flow on the
  exhaust volume, the engine cycle on crank angle, a sample line on time), thesis eq. 5.16-5.18;
* :mod:`~bench.numerics.ring` -- ring-buffer queues of (time, value) rows: a dead time (zero-order
  held) and a sliding-window extreme;
* :mod:`~bench.numerics.zoh` -- exact zero-order-hold discretisation of second-order sections;
* :mod:`~bench.numerics.interp` -- table interpolation;
* :mod:`~bench.numerics.libm` -- the C library's ``pow`` in compiled and plain-Python code alike.

All functions are plain loops over floats, arrays and records that numba compiles
(``bench._jit``); with ``BENCH_NO_JIT=1`` they run as Python with the same results.
"""
