"""The bench's signal catalogue: the public names of SPEC section 15 and the extras.

One table serves the bench's wiring (every part's inputs and outputs are named here), the DAQ
channel list (in this order), the CAN DBC (``.`` -> ``_``), the Rerun entity paths (``.`` ->
``/``) and value clamping before encoding. Ranges are the physical ranges a frame must be able
to carry, not operating limits.

Signals with ``logged=False`` connect parts inside the bench and are not written to the
measurement files (a bench still returns them from ``Bench.step``); a ``bundle`` is a record
(``bench.gas.GAS``, the exhaust gas) that a part reads whole.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Signal:
    name: str
    unit: str
    minimum: float
    maximum: float
    description: str
    logged: bool = True
    bundle: bool = False

    @property
    def component(self) -> str:
        return self.name.split(".", 1)[0]

    @property
    def dbc_name(self) -> str:
        return self.name.replace(".", "_")

    @property
    def entity_path(self) -> str:
        return self.name.replace(".", "/")


_S = Signal


def _internal(name: str, unit: str, lo: float, hi: float, description: str) -> Signal:
    return Signal(name, unit, lo, hi, description, logged=False)


def _bundle(name: str, description: str) -> Signal:
    return Signal(name, "record", 0.0, 0.0, description, logged=False, bundle=True)


SIGNALS: tuple[Signal, ...] = (
    # engine (SPEC 3)
    _S("engine.speed_rpm", "rpm", 0.0, 10000.0, "crank speed"),
    _S("engine.torque_Nm", "Nm", -200.0, 400.0, "true engine (brake-side) torque"),
    _S("engine.map_kPa", "kPa", 0.0, 200.0, "intake manifold absolute pressure"),
    _S("engine.air_flow_gps", "g/s", 0.0, 300.0, "air mass flow into the cylinders"),
    _S("engine.throttle_air_flow_gps", "g/s", -300.0, 300.0, "air mass flow through the throttle"),
    _S("engine.fuel_injected_gps", "g/s", 0.0, 30.0, "fuel mass flow injected"),
    _S("engine.fuel_cylinder_gps", "g/s", 0.0, 30.0, "fuel mass flow into the cylinders"),
    _S("engine.film_mass_mg", "mg", 0.0, 5000.0, "wall-wetting fuel film mass"),
    _S("engine.lambda", "-", 0.0, 10.0, "in-cylinder air/fuel equivalence ratio (10 = no fuel)"),
    _S("engine.stalled", "-", 0.0, 1.0, "1 when the engine has stalled"),
    _S("engine.efficiency", "-", 0.0, 1.0, "brake efficiency: torque x speed / (fuel into the cylinders x LHV)"),
    _S("ecu.lambda_sensor", "-", 0.0, 10.0, "ECU switching sensor's filtered lambda"),
    _S("ecu.fuel_correction", "-", -1.0, 1.0, "closed-loop fuel correction (fraction)"),
    _S("ecu.air_estimate_gps", "g/s", 0.0, 300.0, "ECU air-flow estimate used for fuel metering"),
    _S("ecu.fuel_cut", "-", 0.0, 1.0, "1 while deceleration fuel cut-off is active"),
    _S("exhaust.co_pct", "%", 0.0, 20.0, "engine-out CO, dry"),
    _S("exhaust.co2_pct", "%", 0.0, 20.0, "engine-out CO2, dry"),
    _S("exhaust.hc_ppm", "ppm", 0.0, 100000.0, "engine-out HC, dry, ppm C3 (propane equivalent)"),
    _S("exhaust.nox_ppm", "ppm", 0.0, 10000.0, "engine-out NOx, dry"),
    _S("exhaust.o2_pct", "%", 0.0, 21.0, "engine-out O2, dry"),
    _S("exhaust.h2_pct", "%", 0.0, 20.0, "engine-out H2, dry"),
    # exhaust temperatures and the three-way catalyst (SPEC 20; bench.catalyst)
    _S("exhaust.port_temperature_C", "degC", -50.0, 1400.0, "exhaust gas temperature at the port (map term)"),
    _S("exhaust.cat_inlet_temperature_C", "degC", -50.0, 1400.0,
       "exhaust gas temperature at the catalyst face (after the manifold and pipe walls)"),
    _S("catalyst.oxygen_storage_fill", "-", 0.0, 1.0, "oxygen storage fill (0 empty .. 1 full)"),
    _S("catalyst.brick_temperature_C", "degC", -50.0, 1400.0, "catalyst brick temperature"),
    _S("catalyst.co_conversion", "-", 0.0, 1.0, "CO conversion (1 - out / in)"),
    _S("catalyst.hc_conversion", "-", 0.0, 1.0, "HC conversion (1 - out / in)"),
    _S("catalyst.nox_conversion", "-", 0.0, 1.0, "NOx conversion (1 - out / in)"),
    _S("catalyst.inlet_o2_excess_gps", "g/s", -100.0, 100.0,
       "oxygen excess (+, lean) or deficit (-, rich) of the gas at the catalyst face, g O2/s"),
    _S("tailpipe.co_pct", "%", 0.0, 20.0, "post-catalyst CO, dry"),
    _S("tailpipe.co2_pct", "%", 0.0, 20.0, "post-catalyst CO2, dry"),
    _S("tailpipe.hc_ppm", "ppm", 0.0, 100000.0, "post-catalyst HC, dry, ppm C3"),
    _S("tailpipe.nox_ppm", "ppm", 0.0, 10000.0, "post-catalyst NOx, dry"),
    _S("tailpipe.o2_pct", "%", 0.0, 21.0, "post-catalyst O2, dry"),
    _S("tailpipe.h2_pct", "%", 0.0, 20.0, "post-catalyst H2, dry"),
    _S("tailpipe.lambda", "-", 0.0, 10.0, "post-catalyst lambda (from the elements of the gas)"),
    _S("ecu.post_cat_trim", "-", -0.2, 0.2, "ECU outer trim on the post-catalyst sensor: lambda offset the "
       "pre-catalyst loop sees (lambda settles near 1 - it)"),
    _S("ecu.post_cat_sensor_V", "V", 0.0, 1.2, "post-catalyst switching lambda sensor (rich ~0.85 V, lean ~0.08 V)"),
    # throttle servo and signal generator (SPEC 5)
    _S("throttle.setpoint_deg", "deg", 0.0, 90.0, "throttle servo set point"),
    _S("throttle.angle_deg", "deg", 0.0, 90.0, "throttle plate angle"),
    _S("throttle.source", "-", 0.0, 3.0, "source of the throttle set point: 0 experiment, 1 signal generator, "
       "2 CAN client, 3 safe state (CAN status; not logged as a channel)"),
    # brake (SPEC 4)
    _S("brake.torque_Nm", "Nm", 0.0, 500.0, "brake torque (load cell, filtered)"),
    _S("brake.speed_setpoint_rpm", "rpm", 0.0, 10000.0, "brake speed set point"),
    _S("brake.excitation", "-", 0.0, 1.0, "brake excitation (fraction of full)"),
    _S("brake.mode", "-", 0.0, 2.0, "0 open excitation, 1 constant speed, 2 constant torque"),
    _S("dyno.engine_torque_calc_Nm", "Nm", -500.0, 600.0, "M_ICE = M_brake + J dw/dt (eq. 6.1)"),
    # instruments (SPEC 7)
    _S("lambda_meter.lambda", "-", 0.0, 10.0, "broadband lambda meter"),
    # TES sampling path (SPEC 6), along the exhaust: transport, trigger, valve, bag
    _S("valve.gas_age_s", "s", 0.0, 100.0, "age of the exhaust at the valve (now - made_s), plug flow"),
    _S("valve.trigger_level_kPa", "kPa", 0.0, 200.0, "trigger level (max+min)/2 of MAP"),
    _S("valve.trigger_armed", "-", 0.0, 1.0, "1 once max/min are learned over a load cycle"),
    _S("valve.openings", "-", 0.0, 1000.0, "openings into the current bag"),
    _S("valve.command", "-", 0.0, 1.0, "valve command (0/1)"),
    _S("valve.position", "-", 0.0, 1.0, "valve position (0 closed .. 1 open)"),
    _S("bag.volume_l", "l", 0.0, 1000.0, "bag volume (at standard conditions)"),
    _S("bag.fill", "-", 0.0, 2.0, "bag fill fraction of its capacity"),
    _S("bag.overfill", "-", 0.0, 1.0, "1 when the bag is overfilled"),
    _S("valve.sample_flow_gps", "g/s", 0.0, 300.0, "exhaust mass flow diverted into the bag"),
    _S("valve.catalyst_flow_gps", "g/s", 0.0, 300.0, "exhaust mass flow on to the catalyst/muffler"),
    _S("analyzer.co_pct", "%", 0.0, 20.0, "analyser CO"),
    _S("analyzer.co2_pct", "%", 0.0, 20.0, "analyser CO2"),
    _S("analyzer.hc_ppm", "ppm", 0.0, 100000.0, "analyser HC"),
    _S("analyzer.nox_ppm", "ppm", 0.0, 10000.0, "analyser NOx"),
    _S("analyzer.o2_pct", "%", 0.0, 21.0, "analyser O2"),
    # faults (SPEC 18; bench.faults): each fault's effective value (healthy: 0, the tau factor 1)
    _S("fault.active", "-", 0.0, 14.0, "number of faults active"),
    _S("fault.intake_leak_mm2", "mm2", 0.0, 2000.0, "intake air leak after the throttle: leak area"),
    _S("fault.bag_line_leak_fraction", "-", 0.0, 1.0, "ambient air share in the gas sampled into the bag"),
    _S("fault.analyzer_line_leak_fraction", "-", 0.0, 1.0, "ambient air share in the analyser's sample"),
    _S("fault.misfire_fraction", "-", 0.0, 1.0, "injected misfire: share of cycles that do not fire"),
    _S("fault.injector_scale_error", "-", -1.0, 2.0, "injector scale error: true / commanded fuel - 1"),
    _S("fault.stuck_injector", "-", 0.0, 1.0, "1 while one injector is stuck"),
    _S("fault.air_meter_error", "-", -1.0, 2.0, "air-meter drift: hot-wire reading / true - 1"),
    _S("fault.lambda_sensor_offset", "-", -0.5, 0.5, "lambda-sensor offset (the ECU's sensor sees lambda + it)"),
    _S("fault.lambda_sensor_tau_factor", "-", 0.0, 1000.0, "lambda-sensor time constant factor (1 healthy)"),
    _S("fault.lambda_sensor_stuck", "-", 0.0, 1.0, "1 while the lambda sensor's reading is stuck"),
    _S("fault.map_sensor_offset_kPa", "kPa", -100.0, 100.0, "MAP-sensor offset (the ECU's reading - true)"),
    _S("fault.valve_delay_s", "s", 0.0, 60.0, "sticking sampling valve: extra delay opening and closing"),
    _S("fault.analyzer_drift_fraction", "-", -1.0, 1.0, "analyser span drift so far (reading x (1 + it))"),
    _S("fault.analyzer_span_error", "-", -1.0, 2.0, "analyser span error (reading x (1 + it))"),
    _S("fault.can_silence", "-", 0.0, 1.0, "1 while the bench sends no CAN frames"),
    # real-time loop (SPEC 9)
    _S("loop.jitter_us", "us", 0.0, 1.0e6, "step-start jitter against the deadline"),
    _S("loop.overruns", "-", 0.0, 1.0e9, "count of missed deadlines"),
    # CAN bridge health (SPEC 10; bench.can.bridge.CanBridge.health)
    _S("can.watchdog_state", "-", 0.0, 2.0, "0 off (local control), 1 armed (CAN client in control), 2 tripped"),
    _S("can.control_owner", "-", 0.0, 1.0, "0 local (experiment), 1 CAN client"),
    _S("can.rx_accepted", "-", 0.0, 1.0e9, "command frames accepted"),
    _S("can.rx_rejected_wrong_length", "-", 0.0, 1.0e9, "command frames rejected: wrong length/kind"),
    _S("can.rx_rejected_unknown_id", "-", 0.0, 1.0e9, "command frames rejected: unknown id"),
    _S("can.rx_rejected_bad_crc", "-", 0.0, 1.0e9, "command frames rejected: E2E CRC mismatch"),
    _S("can.rx_rejected_stale_counter", "-", 0.0, 1.0e9, "command frames rejected: alive counter not advanced"),
    _S("can.rx_rejected_out_of_range", "-", 0.0, 1.0e9, "command frames rejected: value out of range"),
    _S("can.rx_dropped", "-", 0.0, 1.0e9, "received frames lost to a full RX queue"),
    _S("can.watchdog_trips", "-", 0.0, 1.0e9, "times the command watchdog tripped"),
    _S("can.safe_state", "-", 0.0, 1.0, "1 while the bench holds the safe state the command watchdog put it in"),
    _S("can.rx_synchronised", "-", 0.0, 1.0e9, "command frames that only synchronised an alive counter"),
    _S("can.rx_unconfirmed", "-", 0.0, 1.0e9, "changed brake / signal-generator commands not applied until repeated"),
    _S("can.rx_undecodable", "-", 0.0, 1.0e9, "received datagrams that are not CAN frames"),
    _S("can.rx_dropped_kernel", "-", 0.0, 1.0e9, "received datagrams the kernel dropped (full socket buffer)"),
    # ---- the Diesel engine (SPEC 21; bench.engine.diesel), published with engine.kind = "diesel"
    _S("engine.boost_kPa", "kPa", 0.0, 600.0, "Diesel boost pressure: inlet manifold, absolute (= engine.map_kPa)"),
    _S("ecu.torque_request_Nm", "Nm", 0.0, 1000.0, "Diesel ECU torque request (pedal share of the full-load curve)"),
    _S("ecu.smoke_limited", "-", 0.0, 1.0, "1 while the smoke limiter caps the injected fuel (Fig. 4.12)"),
    _S("ecu.full_load_torque_Nm", "Nm", 0.0, 1000.0, "Diesel full-load torque at the present speed"),
    _S("engine.intake_temperature_C", "degC", -50.0, 300.0, "Diesel inlet manifold gas temperature"),
    _S("engine.exhaust_manifold_kPa", "kPa", 0.0, 600.0, "exhaust manifold (turbine inlet) pressure, absolute"),
    _S("intercooler.pressure_kPa", "kPa", 0.0, 600.0, "charge-air pressure in the intercooler volume, absolute"),
    _S("intercooler.temperature_C", "degC", -50.0, 300.0, "charge-air temperature after the intercooler"),
    _S("turbo.speed_rad_s", "rad/s", 0.0, 40000.0, "turbocharger shaft speed (eq. 4.12)"),
    _S("turbo.compressor_flow_gps", "g/s", 0.0, 500.0, "compressor mass flow"),
    _S("turbo.turbine_flow_gps", "g/s", 0.0, 500.0, "turbine mass flow (the wastegate's not included)"),
    _S("turbo.compressor_pressure_ratio", "-", 0.0, 5.0, "compressor pressure ratio"),
    _S("turbo.turbine_pressure_ratio", "-", 0.0, 5.0, "turbine expansion ratio"),
    _S("turbo.compressor_outlet_temperature_C", "degC", -50.0, 400.0, "compressor outlet temperature"),
    _S("turbo.compressor_power_kW", "kW", 0.0, 100.0, "compressor shaft power (eq. 4.9 x speed)"),
    _S("turbo.turbine_power_kW", "kW", 0.0, 100.0, "turbine shaft power (eq. 4.11 x speed)"),
    _S("turbo.bearing_power_kW", "kW", 0.0, 10.0, "turbo bearing loss power"),
    _S("egr.rate", "-", 0.0, 1.0, "EGR rate EGR_1 = m_EGR / m_total of the cylinder charge (eq. 4.13)"),
    _S("egr.setpoint", "-", 0.0, 1.0, "EGR_1 set point (Fig. 4.4 landscape; 0 in load steps)"),
    _S("egr.valve_position", "-", 0.0, 1.0, "EGR valve position (0 closed .. 1 open)"),
    _S("egr.flow_gps", "g/s", 0.0, 300.0, "EGR mass flow"),
    _S("exhaust.turbine_outlet_temperature_C", "degC", -50.0, 1400.0, "exhaust temperature after the turbine"),
    _S("exhaust.ei_co_g_per_kg", "g/kg", 0.0, 1000.0, "CO emission index (section 4.4)"),
    _S("exhaust.ei_hc_g_per_kg", "g/kg", 0.0, 1000.0, "HC emission index, C1 basis (section 4.4)"),
    _S("exhaust.ei_nox_g_per_kg", "g/kg", 0.0, 1000.0, "NOx emission index as NO2 (section 4.4)"),
    _S("exhaust.ei_pm_g_per_kg", "g/kg", 0.0, 100.0, "particulate emission index (section 4.4)"),
    _S("exhaust.pm_mg_m3", "mg/m3", 0.0, 10000.0, "engine-out particulates per normal m3 of exhaust"),
    # foreign-log channels (review, SPEC 12; bench.review.column_map targets)
    _S("throttle.position_pct", "%", -5.0, 105.0, "throttle position sensor, % of travel (foreign logs)"),
    _S("ecu.pulse_width_ms", "ms", 0.0, 100.0, "injector pulse width (foreign logs)"),
    _S("ecu.ve_pct", "%", 0.0, 250.0, "ECU fuel-table volumetric efficiency in use (foreign logs)"),
    _S("engine.manifold_temperature_K", "K", 200.0, 500.0, "intake manifold air temperature (foreign logs)"),
    # inside the bench: the wiring between parts (not logged)
    _internal("signal_generator.value_deg", "deg", -90.0, 180.0, "signal generator output (throttle set point source)"),
    _internal("throttle.command_deg", "deg", 0.0, 90.0, "throttle set point of the source in control, to the servo"),
    _internal("throttle.torque_demand_Nm", "Nm", -100.0, 1000.0,
              "the experiment's torque demand while it sets the throttle (NaN otherwise)"),
    _internal("brake.absorbed_torque_Nm", "Nm", 0.0, 1000.0, "true absorbed brake torque (the crank's M_brake)"),
    _internal("brake.held_speed_rpm", "rpm", 0.0, 10000.0, "speed an ideal dyno holds (NaN: the speed is free)"),
    _internal("engine.lambda_at_sensor", "-", 0.0, 10.0, "lambda arriving at the sensor position (before the sensor)"),
    _internal("engine.transport_delay_s", "s", 0.0, 100.0, "plug-flow delay port -> lambda sensor now (eq. 5.18)"),
    _internal("engine.cycle_delay_s", "s", 0.0, 100.0, "engine-cycle delay 4 pi / omega (eq. 5.16)"),
    _internal("engine.torque_lambda1_Nm", "Nm", -200.0, 400.0, "map torque at lambda = 1 (eq. 5.11)"),
    _internal("valve.trigger_fire", "-", 0.0, 1.0, "1 in the step the trigger opens the valve"),
    _internal("valve.mean_position", "-", 0.0, 1.0, "valve position averaged over the step (what the bag takes)"),
    _bundle("engine.port_gas", "exhaust gas leaving the port (bench.gas.GAS)"),
    _bundle("valve.gas", "exhaust gas at the sampling valve (bench.gas.GAS)"),
    _bundle("tailpipe.gas", "exhaust gas after the catalyst (bench.gas.GAS)"),
    _bundle("fault.engine", "the engine's faults (bench.engine.core.FAULTS)"),
    # ---- hybrid drive cycles (SPEC 22; bench/hybrid), only in benches of kind 'cycle'
    _S("cycle.speed_ref_kmh", "km/h", 0.0, 300.0, "the drive cycle's speed at this time"),
    _S("vehicle.speed_kmh", "km/h", 0.0, 300.0, "vehicle speed"),
    _S("vehicle.distance_km", "km", 0.0, 10000.0, "distance driven"),
    _S("driver.trace_error_kmh", "km/h", -300.0, 300.0, "vehicle speed - cycle speed"),
    _S("driver.force_demand_N", "N", -1e5, 1e5, "the driver's wheel force demand (PI + feed-forward)"),
    _S("driver.trace_rms_kmh", "km/h", 0.0, 300.0, "RMS trace error so far"),
    _S("driver.out_of_band_s", "s", 0.0, 1e6, "time outside the regulation band while the powertrain was not limited"),
    _S("hybrid.tractive_power_W", "W", -1e6, 1e6, "tractive power demand P_tractive (wheel force demand x speed)"),
    _S("hybrid.ice_power_request_W", "W", -1e6, 1e6, "P_tractive + P_aux + k (SOC* - SOC): eq. 2's input, before the filter"),
    _S("hybrid.ice_power_demand_W", "W", 0.0, 1e6, "P*_ice: eq. 2's output, after the filter (tau_ice)"),
    _S("hybrid.ice_speed_setpoint_rpm", "rpm", 0.0, 10000.0, "ICE speed the dyno holds (best-efficiency line / gear)"),
    _S("hybrid.ice_torque_demand_Nm", "Nm", -100.0, 1000.0,
       "ICE torque demand to the throttle (the bench engine's share: P*_ice / omega / hybrid.ice_scale)"),
    _S("hybrid.ice_power_W", "W", -1e6, 1e6, "ICE shaft power (the engine's torque x speed x hybrid.ice_scale)"),
    _S("hybrid.gear", "-", 0.0, 10.0, "parallel hybrid's gear (0: clutch open; series: 0)"),
    _S("hybrid.clutch", "-", 0.0, 1.0, "strigear's clutch (app. F eq. 9-10): 1 closed, a parallel hybrid; 0 series"),
    _S("hybrid.em1_torque_Nm", "Nm", -5000.0, 5000.0, "traction machine torque"),
    _S("hybrid.em2_torque_Nm", "Nm", -5000.0, 5000.0, "generator torque (series; on the crank)"),
    _S("hybrid.battery_power_W", "W", -1e6, 1e6, "battery terminal power (+ discharge)"),
    _S("hybrid.soc", "-", -1.0, 2.0, "battery state of charge"),
    _S("hybrid.fuel_g", "g", 0.0, 1e6, "fuel used so far"),
    _S("hybrid.fuel_l_per_100km", "l/100km", 0.0, 1e4, "fuel used per distance so far"),
    _S("hybrid.fuel_soc_corrected_g", "g", -1e6, 1e6, "fuel corrected to the starting SOC (bench.hybrid.model)"),
    _S("hybrid.fuel_soc_corrected_l_per_100km", "l/100km", -1e4, 1e4, "SOC-corrected fuel per distance"),
    _S("hybrid.co_g_per_km", "g/km", 0.0, 1e5, "CO per distance so far (tailpipe with the catalyst)"),
    _S("hybrid.hc_g_per_km", "g/km", 0.0, 1e5, "HC (CH1.85) per distance so far (tailpipe with the catalyst)"),
    _S("hybrid.nox_g_per_km", "g/km", 0.0, 1e5, "NOx (as NO2) per distance so far (tailpipe with the catalyst)"),
    _S("hybrid.co_g", "g", 0.0, 1e6, "CO so far"),
    _S("hybrid.hc_g", "g", 0.0, 1e6, "HC so far"),
    _S("hybrid.nox_g", "g", 0.0, 1e6, "NOx so far"),
    _S("hybrid.battery_throughput_kWh", "kWh", 0.0, 1e5, "integral of |battery power|"),
    _S("hybrid.energy_residual_J", "J", -1e12, 1e12, "what the cycle's energy book does not close"),
)

BY_NAME: dict[str, Signal] = {s.name: s for s in SIGNALS}


def register(*signals: Signal) -> None:
    """Add signals to the catalogue at run time (a part kept outside this package declares its
    own); a name already there must keep its definition."""
    global SIGNALS
    new = []
    for s in signals:
        old = BY_NAME.get(s.name)
        if old is not None and old != s:
            raise ValueError(f"signal {s.name!r} is already in the catalogue as {old}")
        if old is None:
            new.append(s)
            BY_NAME[s.name] = s
    SIGNALS = SIGNALS + tuple(new)


def signal(name: str) -> Signal:
    try:
        return BY_NAME[name]
    except KeyError:
        import difflib

        near = difflib.get_close_matches(name, BY_NAME, n=5)
        raise KeyError(f"unknown signal {name!r}; nearest: {', '.join(near) or 'none'}") from None


def clamp(name: str, value: float) -> float:
    s = BY_NAME[name]
    return min(max(value, s.minimum), s.maximum)


# ---------------------------------------------------------------- what is drawn together
# The panel layout of the Rerun blueprint (bench.rerun_sink) and the PNG plots
# (bench.review.plots): each panel is (title, views), each view (name, signal names); a view whose
# signals are all absent from a log is left out.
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
    # --- the Diesel (engine.kind = "diesel"; absent from an SI log, so left out there)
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
    sig = BY_NAME.get(name)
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
