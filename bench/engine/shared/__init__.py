"""The physics both engines use (the SI engine of ``bench.engine`` and the Diesel of
``bench.engine.diesel``): the crank, the engine-cycle and plug-flow delays, the exhaust gas at the
pipe, and the engine protocol the bench reads either through."""
