"""An FMU of the bench's engine: ``bench fmu export [-o FILE]`` packs :class:`bench.fmu.slave.BenchEngine`
(pythonfmu; the optional dependency ``fmu``) into an FMI 2 co-simulation FMU."""

from __future__ import annotations

from pathlib import Path


def export(out: str | Path = "BenchEngine.fmu") -> Path:
    """Write the FMU to ``out`` (a file name ending in .fmu, or a folder); returns its path."""
    from pythonfmu.builder import FmuBuilder  # (pythonfmu: the optional dependency fmu)

    out = Path(out)
    folder = out.parent if out.suffix == ".fmu" else out
    folder.mkdir(parents=True, exist_ok=True)
    built = Path(FmuBuilder.build_FMU(Path(__file__).with_name("slave.py"), dest=folder))
    if out.suffix == ".fmu" and built != out:
        built.replace(out)
        built = out
    return built
