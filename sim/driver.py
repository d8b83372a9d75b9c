"""Driver model: PI control on the speed error with anti-windup (paper, sec. IV).

The output u is saturated to [-1, 1]; u > 0 is throttle (a fraction of the traction motor's
torque limit), u < 0 is brake (a fraction of the total brake force). Anti-windup is
conditional integration: the integrator holds while the output is saturated and the error
would drive it further into saturation.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class DriverParams:
    """The driver's PI gains; the command is dimensionless, in [-1, 1].

    Attributes:
        kp_per_m_s: [1/(m/s)] proportional gain on the speed error. Default: tuned to stay
            within the +-2 mph band of regulatory drive schedules (docs/models.md).
        ki_per_m: [1/m] integral gain on the integrated speed error. Default: the same
            tuning.
    """

    kp_per_m_s: float = 1.2
    ki_per_m: float = 0.4


@dataclass(slots=True)
class DriverState:
    integral_m: float  # integral of the speed error, m


def step(p: DriverParams, s: DriverState, v_ref: float, v: float, dt: float) -> tuple[
    DriverState, float
]:
    """One control step: returns the new state and the command u in [-1, 1]."""
    err = v_ref - v
    integ = s.integral_m + err * dt
    raw = p.kp_per_m_s * err + p.ki_per_m * integ
    if raw > 1.0:
        if err > 0.0:
            integ = s.integral_m
        u = 1.0
    elif raw < -1.0:
        if err < 0.0:
            integ = s.integral_m
        u = -1.0
    else:
        u = raw
    return DriverState(integ), u
