"""The analyser and the TES sampler over AK (test-bench automation's ASCII protocol): ``bench run --ak``.

bench.ak.telegram: framing and answers; bench.ak.device: the function codes and the unit's
state; bench.ak.server: the TCP server of a run. User page: docs/ak.md.
"""
