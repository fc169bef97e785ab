"""hover-faults: a rotor loses half its effectiveness or fails during the closed loop of hover-allocation;
allocators unaware of it against allocators informed (beyond the thesis; its introduction names fault
tolerance as a motivation for control allocation).

The loop is hover-allocation's (Super-Twisting, encoders, D(z), input mappings, full nonlinear plant
at 1 kHz). At ``fault_time`` rotor i of the plant starts to act with effectiveness eta: its thrust and
torques scale with eta (the plant receives sqrt(eta) U_i). Variants:

* ``unaware``: the controller keeps allocating on the healthy B_u(x^);
* ``scaled``: from the fault time it allocates on B_u(x^) diag(eta) (and, with the shifted box of
  (8.37), for the offset B diag(eta) 1 u0^2 that is no longer in the nullspace);
* ``bounds``: for a failed rotor (eta = 0) its bounds collapse to U_i = 0 V, the other columns stay.

Reported per method: e_abs (8.51) summed over the angles before the fault and after it, the
allocation error e_v after it, and whether the attitude is held: the run did not diverge (every angle
error below 60 deg, |theta| < 45 deg) and the largest angle error over the last second is below
:data:`HOLD_ERROR_DEG`.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from problems.hover import Hover
from problems.hover_control import closed_loop
from studies.hover_allocation import METHODS, build_controller, metrics, reference, timing
from workbench.errors import InvalidValueError

NAME = "hover-faults"

VARIANTS = ("unaware", "scaled", "bounds")
#: The attitude counts as held when the largest angle error over the last second stays below this.
HOLD_ERROR_DEG = 10.0


@dataclass
class Config:
    t_end: float = 3.0
    fault_time: float = 1.5
    dt: float = 1e-3
    u0: float = 2.0
    scenario: str = "sine"
    amplitude_deg: list[float] = field(default_factory=lambda: [10.0, 10.0, 20.0])
    period: float = 8.0
    methods: list[str] = field(default_factory=lambda: ["TA", "WPINV", "DA", "RPINV", "ERPINV13", "WLS", "EPA"])
    #: [rotor (1-based), effectiveness after the fault]
    faults: list[list[float]] = field(default_factory=lambda: [[1, 0.5], [1, 0.0]])
    variants: list[str] = field(default_factory=lambda: list(VARIANTS))


def tasks(config: Config) -> Iterable[dict]:
    unknown = sorted(set(config.methods) - set(METHODS)) + sorted(set(config.variants) - set(VARIANTS))
    if unknown:
        raise InvalidValueError(f"methods/variants: unknown {unknown}; methods {list(METHODS)}, variants {VARIANTS}")
    if not 0 < config.fault_time < config.t_end:
        raise InvalidValueError(f"fault_time: expected 0 < fault_time < t_end = {config.t_end}, "
                                f"got {config.fault_time}")
    for rotor, eta in config.faults:
        if int(rotor) != rotor or not 1 <= rotor <= 4 or not 0 <= eta <= 1:
            raise InvalidValueError(f"faults: expected [rotor 1..4, effectiveness 0..1], got {[rotor, eta]}")
        for method in config.methods:
            for variant in config.variants:
                if (variant == "bounds" and eta > 0) or (method == "TA" and variant != "unaware"):
                    continue  # bounds only describe a failed rotor; (8.50) has a fixed matrix
                yield {"id": f"{method}-rotor{int(rotor)}-{eta:g}-{variant}", "method": method, "rotor": int(rotor),
                       "effectiveness": float(eta), "variant": variant, "t_end": config.t_end,
                       "fault_time": config.fault_time, "dt": config.dt, "u0": config.u0,
                       "scenario": config.scenario, "amplitude_deg": list(config.amplitude_deg),
                       "period": config.period}


def run_task(spec: dict) -> dict:
    t0 = time.perf_counter()
    plant = Hover()
    eta = np.ones(4)
    eta[spec["rotor"] - 1] = spec["effectiveness"]
    informed = {"scaled": "scale", "bounds": "bounds"}.get(spec["variant"])

    def inform(controller):
        controller.set_actuator_health(eta, informed=informed)

    controller = build_controller(spec["method"], spec["u0"])
    signals = reference(spec["scenario"], spec["amplitude_deg"], spec["period"], plant.equilibrium)
    fault = (spec["fault_time"], eta) if informed is None else (spec["fault_time"], eta, inform)
    log = closed_loop(controller, signals, spec["t_end"], dt=spec["dt"], plant=plant, fault=fault)
    before = metrics(log, 0.0, spec["fault_time"])
    after = metrics(log, spec["fault_time"])
    last = log.t >= log.t[-1] - 1.0 if log.steps else np.zeros(0, dtype=bool)
    last_error = float(np.degrees(np.abs(log.x[last, :3] - log.reference[last])).max()) if last.any() else np.inf
    held = not log.diverged and last_error < HOLD_ERROR_DEG
    return {"id": spec["id"], "method": spec["method"], "rotor": spec["rotor"], "effectiveness": spec["effectiveness"],
            "variant": spec["variant"], "before": before, "after": after, "held": held,
            "last_second_max_error_deg": last_error, "diverged": log.diverged, "diverged_at": log.diverged_at,
            "non_finite_voltages": int((~np.isfinite(log.U)).any(axis=1).sum()), "fallbacks": log.fallbacks,
            "timing": {**timing(log), "task_s": time.perf_counter() - t0}}


def summarize(records: list[dict], config: Config) -> dict:
    rows = []
    order = {m: i for i, m in enumerate(METHODS)}
    for rec in sorted(records, key=lambda r: (r["rotor"], -r["effectiveness"], order[r["method"]],
                                              VARIANTS.index(r["variant"]))):
        rows.append({"fault": f"rotor {rec['rotor']} at {100 * rec['effectiveness']:.0f} %", "method": rec["method"],
                     "allocator": rec["variant"], "sum e_abs before [deg]": round(rec["before"]["e_abs_sum_deg"], 3),
                     "sum e_abs after [deg]": round(rec["after"]["e_abs_sum_deg"], 3),
                     "e_abs after phi/theta/psi [deg]": "/".join(f"{e:.2f}" for e in rec["after"]["e_abs_deg"]),
                     "e_v after": f"{100 * rec['after']['e_v']:.0f} %",
                     "max error last 1 s [deg]": round(rec["last_second_max_error_deg"], 2),
                     "attitude held": "yes" if rec["held"] else ("diverged" if rec["diverged"] else "no"),
                     "alloc median [us]": round(rec["timing"]["allocation_median_us"], 1),
                     "alloc max [us]": round(rec["timing"]["allocation_max_us"], 1),
                     "alloc CPU median / max [us]": f"{rec['timing']['allocation_cpu_median_us']:.1f} / "
                                                    f"{rec['timing']['allocation_cpu_max_us']:.1f}",
                     "x real time (CPU)": round(rec["timing"]["realtime_factor_cpu"], 2)})
    notes = [
        f"Reference: {config.scenario}, amplitudes {config.amplitude_deg} deg, period {config.period:g} s; fault at "
        f"t = {config.fault_time:g} s of {config.t_end:g} s; u0 = {config.u0} V; same controller tuning as "
        "hover-allocation.",
        "e_abs (8.51) before = over [0, t_fault), after = over [t_fault, t_end]. e_v is measured on the control "
        "model the allocator was given (for 'unaware' the healthy one, so it does not see the lost torque). "
        f"'attitude held': no divergence and every angle error below {HOLD_ERROR_DEG:g} deg over the last second.",
        "Allocator times per step are wall-clock times around each allocator call in the loop (median, and max "
        "including scheduler pauses on a shared machine); 'x real time (CPU)' is simulated time over the loop's CPU "
        "time, the one-core speed.",
        "A failed rotor leaves three positive-only actuators for three torques: the attainable set no longer "
        "contains a neighbourhood of v = 0, so some torque directions are lost whatever the allocator knows.",
    ]
    return {"tables": {"Rotor faults: tracking before and after": rows}, "figures": {}, "notes": notes}


if __name__ == "__main__":
    from workbench.runner import print_serial_run

    print_serial_run(sys.modules[__name__], Config())
