"""bench: an engine dynamometer and TES test-bench emulator (Strandh, Lund 2002)."""

__version__ = "0.1.0"
