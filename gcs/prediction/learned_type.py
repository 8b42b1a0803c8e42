"""A vehicle type written from a vehicle's logs.

The logs say what the vehicle is (its SYS_AUTOSTART), its drag (which the station's PX4 setpoint
shaping adds to the acceleration: :func:`drag`), and where it could not do what it was asked: a
limit is lowered to what the vehicle flew where the setpoints asked for clearly more (it saturated
there), and otherwise kept from the template, which the logs do not contradict. What no log shows
(mass, inertia, the model's sliding-mode gains, the shaping's gains) comes from the template type.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from gcs.core.frames import up_axis
from gcs.core.vehicle_types import GRAVITY, VehicleType
from gcs.logs.flight import Segment
from gcs.prediction.response import ResponseModel

SATURATED = 0.9  # the vehicle flew less than this share of what it was asked: a limit it could not exceed
QUANTILE = 99.5  # percent: the top of what was asked and flown, past one-sample glitches


def _top(values: np.ndarray) -> float:
    return float(np.percentile(values, QUANTILE)) if len(values) else 0.0


def _rate(x: np.ndarray, dt: float, span: float = 0.2) -> np.ndarray:
    """The rate of change of ``x`` (T, 3) over ``span`` s, centred: a held 50 Hz setpoint's, without its steps."""
    k = max(1, round(span / dt / 2))
    padded = np.concatenate([np.repeat(x[:1], k, axis=0), x, np.repeat(x[-1:], k, axis=0)])
    return (padded[2 * k:] - padded[:-2 * k]) / (2 * k * dt)


def measured(segments: list[Segment]) -> dict[str, dict[str, float]]:
    """Per limit, the top of what the setpoints asked and of what the vehicle flew (m/s, degrees)."""
    ref_v = np.concatenate([np.where(np.isfinite(s.ref_velocity), s.ref_velocity, _rate(s.ref_position, s.dt))
                            for s in segments])
    v = np.concatenate([s.velocity for s in segments])
    tilt = np.concatenate([np.degrees(np.arccos(np.clip(np.cos(s.attitude[:, 0]) * np.cos(s.attitude[:, 1]), -1, 1)))
                           for s in segments])
    return {"speed": {"asked": _top(np.linalg.norm(ref_v[:, :2], axis=1)),
                      "flown": _top(np.linalg.norm(v[:, :2], axis=1))},
            "climb": {"asked": _top(ref_v[:, 2]), "flown": _top(v[:, 2])},
            "descent": {"asked": _top(-ref_v[:, 2]), "flown": _top(-v[:, 2])},
            "tilt": {"flown": _top(tilt)}, "drag": dict(zip(("per_kg", "r2"), drag(segments), strict=True))}


def drag(segments: list[Segment]) -> tuple[float, float]:
    """The airframe's linear drag (1/s, the same on every axis) from how far it tilts for what it does, and the
    share of the horizontal force it explains (R^2).

    Thrust acts along the body's z axis d: a_h = u d_h - c v_h and a_z = u d_z - g - c v_z, so, the thrust u
    eliminated, a_h - (a_z + g) d_h / d_z = c (v_z d_h / d_z - v_h): one number by least squares over every
    sample. PX4 SIH (SIH_KDV / SIH_MASS 1.0 and 1.33 /s): 1.01 and 1.30 from calibration flights, R^2 0.98."""
    xs, ys = [], []
    for s in segments:
        k = max(1, round(0.05 / s.dt))  # accelerations over 0.1 s: the 30 Hz positions' steps averaged out
        v = s.velocity[k:-k]
        a = (s.velocity[2 * k:] - s.velocity[:-2 * k]) / (2 * k * s.dt)
        axis = up_axis(s.attitude[k:-k])
        slope = axis[:, :2] / axis[:, 2:]
        ys.append((a[:, :2] - (a[:, 2:] + GRAVITY) * slope).ravel())
        xs.append((v[:, 2:] * slope - v[:, :2]).ravel())
    x, y = np.concatenate(xs), np.concatenate(ys)
    c = float(x @ y / (x @ x))
    return c, float(1.0 - np.var(y - c * x) / np.var(y))


def _limit(template: float, top: dict[str, float]) -> float:
    if top["asked"] > 0 and top["flown"] < SATURATED * top["asked"]:
        return round(min(template, top["flown"]), 2)
    return template


def learned_type(name: str, template: VehicleType, model: ResponseModel, segments: list[Segment]) -> VehicleType:
    """The type ``name``: the template's, with the logs' airframe, drag and the limits they show."""
    tops = measured(segments)
    p = template.position
    position = p.model_copy(update={
        "max_velocity": _limit(p.max_velocity, tops["speed"]),
        "max_climb_rate": _limit(p.climb_rate, tops["climb"]),
        "max_descent_rate": _limit(p.descent_rate, tops["descent"])})
    newtons = round(tops["drag"]["per_kg"] * template.airframe.mass, 4)  # N s/m: what the shaping divides by the mass
    airframe = template.airframe.model_copy(update={"drag_translational": [newtons] * 3})
    return VehicleType.model_validate(template.model_dump() | {
        "name": name, "autostart": model.record.get("airframe") or template.autostart,
        "description": f"learned by gcs learn from {model.record['seconds']:.0f} s of flight in "
                       f"{len(model.record['sources'])} log(s); what the logs do not show is {template.name}'s",
        "airframe": airframe.model_dump(), "position": position.model_dump()})


def write_type(vtype: VehicleType, template: VehicleType, tops: dict, path: Path) -> None:
    """The type as YAML, headed by what was measured and where each part came from."""
    lines = [f"# {vtype.name}: written by gcs learn. From the logs: autostart (SYS_AUTOSTART, where they have it),",
             "# airframe.drag_translational (the drag its tilt shows, times the template's mass) and the position",
             f"# limits where the vehicle saturated; the rest is {template.name}'s.",
             "# measured (p99.5): " + ", ".join(
                 f"{k} " + "/".join(f"{w} {v:.2f}" for w, v in top.items()) for k, top in tops.items() if k != "drag"),
             f"# drag {tops['drag']['per_kg']:.3f} /s (explains {tops['drag']['r2']:.1%} of the horizontal force)"]
    body = yaml.safe_dump(vtype.model_dump(exclude_none=True), sort_keys=False)
    path.write_text("\n".join(lines) + "\n" + body)

