"""bench as a library: run the thesis's step, change the film's time constant, compare.

    python examples/library_run.py

Runs ``step_up`` twice (tau 1.0 s and 0.5 s), reads both measurements as pandas DataFrames and
prints the lean excursion after the torque step (thesis Fig. 5.5: a faster film, a smaller excursion).
"""

from __future__ import annotations

import argparse
import tempfile

import bench


def main(argv: list[str] | None = None) -> None:
    argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter).parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        for tau in (1.0, 0.5):
            run = bench.run("step_up", overrides={"engine.wall_wetting.tau_s": tau}, out=f"{tmp}/tau{tau}")
            df = run.to_dataframe()
            after = df.loc[2.0:4.0, "engine.lambda"]
            print(f"tau {tau:.1f} s: {run.outcome}; lambda max after the step {after.max():.3f} "
                  f"(summary {run.summary['lambda_max']:.3f}); {len(df)} rows in {run.run_dir.name}")


if __name__ == "__main__":
    main()
