"""The package's version (declared here once; ``bench.__version__`` is this one)."""

__version__ = "0.1.0"
