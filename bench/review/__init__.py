"""Offline review (SPEC 12): load run folders, MDF4 files and foreign CSV logs into one
:class:`~bench.review.logs.Log`, summarise them, plot them, write Rerun recordings.

``PANELS`` is the one panel layout shared by the Rerun blueprint (``bench.rerun_sink``)
and the PNG plots (``bench.review.plots``): each panel is ``(title, views)``, each view
``(name, signal names)``; a view whose signals are all absent from a log is left out.
"""

from __future__ import annotations
from bench import signals as catalogue  # (BY_NAME read at each call: a test or plug-in may add signals)

# fmt: off
PANELS: tuple[tuple[str, tuple[tuple[str, tuple[str, ...]], ...]], ...] = (
    ("throttle, pressure, torque", (
        ("throttle", ("throttle.setpoint_deg", "throttle.angle_deg", "throttle.position_pct")),
        ("manifold pressure", ("engine.map_kPa", "valve.trigger_level_kPa")),
        ("torque", ("engine.torque_Nm", "brake.torque_Nm", "dyno.engine_torque_calc_Nm")),
    )),
    ("speed", (
        ("speed", ("engine.speed_rpm", "brake.speed_setpoint_rpm")),
    )),
    ("lambda", (
        ("lambda", ("ecu.lambda_sensor", "lambda_meter.lambda", "engine.lambda")),
    )),
    ("fuel", (
        ("fuel", ("engine.fuel_injected_gps", "engine.fuel_cylinder_gps", "ecu.pulse_width_ms")),
        ("film and correction", ("engine.film_mass_mg", "ecu.fuel_correction")),
    )),
    ("valve and bag", (
        ("valve", ("valve.command", "valve.position")),
        ("bag", ("bag.volume_l",)),
    )),
    ("analyser gases", (
        ("gases %", ("analyzer.co_pct", "analyzer.co2_pct", "analyzer.o2_pct")),
        ("gases ppm", ("analyzer.hc_ppm", "analyzer.nox_ppm")),
    )),
    ("exhaust temperature and catalyst", (
        ("temperatures", ("exhaust.port_temperature_C", "exhaust.cat_inlet_temperature_C",
                          "catalyst.brick_temperature_C")),
        ("conversion and storage", ("catalyst.co_conversion", "catalyst.hc_conversion", "catalyst.nox_conversion",
                                    "catalyst.oxygen_storage_fill")),
        ("post-catalyst sensor", ("ecu.post_cat_sensor_V",)),
    )),
    # ---- the Diesel (engine.kind = "diesel"; absent from an SI log, so left out there)
    ("Diesel turbo, EGR and smoke limiter", (
        ("torque request", ("ecu.torque_request_Nm", "ecu.full_load_torque_Nm")),
        ("turbo speed", ("turbo.speed_rad_s",)),
        ("boost and exhaust pressure", ("engine.boost_kPa", "engine.exhaust_manifold_kPa", "intercooler.pressure_kPa")),
        ("EGR and smoke limiter", ("egr.rate", "egr.setpoint", "egr.valve_position", "ecu.smoke_limited")),
        ("particulates", ("exhaust.pm_mg_m3",)),
    )),
)
# fmt: on

#: x and y of the speed-torque loop of Fig. 6.1; the first torque signal present is used.
LOOP_SPEED = "engine.speed_rpm"
LOOP_TORQUES = ("dyno.engine_torque_calc_Nm", "engine.torque_Nm", "brake.torque_Nm")
#: signals drawn with a lambda = 1 reference line
LAMBDA_SIGNALS = ("ecu.lambda_sensor", "lambda_meter.lambda", "engine.lambda")


#: labels where the catalogue's description is a formula rather than a name
LABELS = {"dyno.engine_torque_calc_Nm": "engine torque M_ICE = M_brake + J dω/dt (eq. 6.1)"}


def signal_label(name: str, unit: str | None = None, short: bool = False) -> str:
    """A plot label for a signal: the catalogue's description and unit ("crank speed [rpm]"),
    not the raw name; a name the catalogue does not know stays as it is. ``short``: the
    description up to its first comma or parenthesis."""
    sig = catalogue.BY_NAME.get(name)
    text = name
    if sig is not None:
        text = LABELS.get(name) or sig.description.replace(" (foreign logs)", "")
        if short:
            for sep in (" (", ", "):
                text = text.split(sep, 1)[0]
        unit = sig.unit if unit is None else unit
    return text + (f" [{unit}]" if unit and unit != "-" else "")


def present_panels(channels) -> list[tuple[str, list[tuple[str, list[str]]]]]:
    """``PANELS`` restricted to the signals in ``channels`` (empty views/panels dropped)."""
    have = set(channels)
    out = []
    for title, views in PANELS:
        vs = [(name, [s for s in sigs if s in have]) for name, sigs in views]
        vs = [(name, sigs) for name, sigs in vs if sigs]
        if vs:
            out.append((title, vs))
    return out


def loop_torque(channels) -> str | None:
    """The torque signal of the speed-torque loop, or None when the loop cannot be drawn."""
    have = set(channels)
    if LOOP_SPEED not in have:
        return None
    return next((t for t in LOOP_TORQUES if t in have), None)
