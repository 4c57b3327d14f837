"""The sample-line air leak of the thesis's TES bags, by element balance (for table_6_1/table_6_2).

Both thesis bags are rich by their CO (Table 6.1: 2.25 %, Table 6.2: 3.3 %) and yet hold oxygen
(2.0 % and 1.0 %). A rich burnt gas carries almost no O2: its oxygen went to CO and H2. Ambient
air leaking into the sampled gas (a leak in the bag's line, drawn under suction by the analyser's
pump) dilutes every gas by (1 - f) and adds f x 20.95 % O2. So each bag gives two equations in two
unknowns, the lambda of the gas and the leak f:

    CO_bag = (1 - f) CO(lambda)        O2_bag = (1 - f) O2(lambda) + f x 20.95 %

with CO(lambda) and O2(lambda) the engine model's own burnt gas at the TES loop's mean point
(bench/engine/chemistry.py: element balance of CH1.87 with the water-gas shift and the map's
cylinder-to-cylinder spread, which leaves a little O2 in a rich gas). The script solves them for
both tables with the model's own functions (``SIEngine.exhaust_state``, ``dilute_with_air``).

The stationary columns need no leak: CO 0.4 / O2 0.88 % and CO 0.8 / O2 0.72 % are what an
engine near lambda 1 makes (the model at lambda 1: CO 0.54, O2 0.78 %); so the leak is in the
bag's line only (``where = "bag"``), and, being one fitting of one sampling system, the same in
both tables.

Run: ``python scripts/leak_from_element_balance.py``.
"""

from __future__ import annotations

import math

THESIS_BAGS = {  # (CO %, O2 %) of the transient bag (thesis Tables 6.1 and 6.2)
    "table_6_1": (2.25, 2.0),
    "table_6_2": (3.3, 1.0),
}
SPEED_RPM = 2000.0
THROTTLE_DEG = 15.85  # the TES loop's mean throttle (tes_rising / tes_falling)


def diluted_model(speed_rpm: float = SPEED_RPM, throttle_deg: float = THROTTLE_DEG):
    """A function (lambda, f) -> dry composition of the model's gas at lambda diluted with f of air."""
    from bench.engine.chemistry import dilute_with_air
    from bench.engine.model import SIEngine
    from bench.gas import new_gas
    from bench.instruments.analyzer import dry_composition
    from bench.gas import from_record

    eng = SIEngine()
    sp = eng.steady_point(throttle_deg, speed_rpm)
    air_kgps, omega = sp.air_flow_gps * 1e-3, speed_rpm * math.pi / 30.0

    def comp(lam: float, f: float) -> dict[str, float]:
        g = new_gas()
        eng.exhaust_state(lam, air_kgps, omega, 1.0, out=g)
        dilute_with_air(g, f)
        return dry_composition(from_record(g))

    return comp


def solve(co_pct: float, o2_pct: float, comp=None) -> tuple[float, float]:
    """(lambda, f): the model's gas at lambda with f of air in it reads ``co_pct`` and ``o2_pct``."""
    from scipy.optimize import brentq

    comp = comp or diluted_model()

    def lam_for(f: float) -> float:  # the lambda whose diluted CO matches
        return brentq(lambda lam: comp(lam, f)["co_pct"] - co_pct, 0.6, 1.0, xtol=1e-10)

    f = brentq(lambda f: comp(lam_for(f), f)["o2_pct"] - o2_pct, 0.0, 0.5, xtol=1e-10)
    return lam_for(f), f


def main(argv: list[str] | None = None) -> int:
    import argparse

    argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter).parse_args(argv)
    comp = diluted_model()
    ref = comp(1.0, 0.0)
    print(f"model gas at lambda 1 (the TES loop's mean point, {SPEED_RPM:g} rpm, throttle {THROTTLE_DEG} deg): "
          f"CO {ref['co_pct']:.2f} %, O2 {ref['o2_pct']:.2f} %")
    fs = []
    for name, (co, o2) in THESIS_BAGS.items():
        lam, f = solve(co, o2, comp)
        undiluted = comp(lam, 0.0)
        fs.append(f)
        print(f"{name}: bag CO {co} %, O2 {o2} % -> gas lambda {lam:.3f} (its own CO {undiluted['co_pct']:.2f} %, "
              f"O2 {undiluted['o2_pct']:.2f} %), leak f = {f:.4f} ({100 * f:.1f} % of the sampled moles ambient air)")
    print(f"one leak for both: f = {sum(fs) / len(fs):.3f} (mean; the two estimates {min(fs):.3f}-{max(fs):.3f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
