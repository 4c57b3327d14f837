"""bench: an engine dynamometer and TES test-bench emulator (Strandh, Lund 2002).

As a library (bench/api.py): ``bench.run(EXPERIMENT, overrides={...}, out=...)`` runs an
experiment and returns a Run (folder, outcome, summary, ``to_dataframe()``);
``bench.load_run(PATH)`` opens a run folder. Both are imported on first use, so ``import bench``
stays cheap.
"""

from bench.version import __version__

__all__ = ["run", "load_run", "Run", "__version__"]


def __getattr__(name: str):
    if name in ("run", "load_run", "Run"):
        from bench import api  # (on first use: ``import bench`` stays cheap, as the docstring says)

        return getattr(api, name)
    raise AttributeError(f"module 'bench' has no attribute {name!r}")
