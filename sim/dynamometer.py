"""The engine on a speed-controlled AC dynamometer: one shaft, its inertia, the dyno's PI
speed loop and the engine's torque response.

Shaft (engine and dyno rotors rigidly coupled through the torque flange), SI throughout:

    J w' = T_e - T_d,          J = J_e + J_d

Dyno speed loop: the drive's own PI controller, running at its kHz rate (continuous here),
on the speed error to its ramped set point w_ref:

    T_d = q + Kp (w - w_ref),  q' = Ki (w - w_ref)

so that in steady state the dyno absorbs exactly the engine's torque (q = T_e, w = w_ref).
The gains place the closed loop's poles at natural frequency w_n and damping zeta:
Kp = 2 zeta w_n J, Ki = w_n^2 J. The loop's zero at Ki/Kp makes a set-point step overshoot
even at zeta = 1 (by e^-2 = 13.5 %: `step_overshoot`). The dyno ramps its set point toward
the host's w_set at `speed_ramp_rad_s2` at most; the loop (type 2) follows a ramp without
steady error and, at zeta = 1, overshoots its end by a / (e w_n) at most (a: the ramp rate;
2.3 rad/s, 22 rpm, for 160 rad/s^2 at 4 Hz). The ramp also keeps the dyno's torque within
its rating: J a = 190 N m above the engine's torque while the shaft accelerates.

Engine torque: the command is clipped to [0, full load at the shaft's speed], passes the
ECU's torque ramp limiter (rise limited by turbocharger and smoke limiter, fall by the fuel
cut), is scaled by the run's torque scale (a run-to-run variation: ambient, fuel, injector
drift) and reached with the first-order lag of the turbocharger and fuel path:

    T_e' = (scale * T_c - T_e) / tau_e

What the torque flange between engine and dyno measures is not T_e: part of the engine's
torque accelerates the engine's own inertia,

    T_f = T_e - J_e w' = T_e - (J_e / J)(T_e - T_d).

Over a control period dt, with w_ref and the engine's target held, the linear part
x = [w, q, T_e] is advanced exactly, x(k+1) = Phi x(k) + Gamma [w_ref, scale T_c] (zero-order
hold; Phi and Gamma from one matrix exponential at build time); the full-load curve then
bounds T_e, and a shaft brought to rest stays there (it does not turn backwards, and the
dyno's integral holds no more than the engine's torque).

Figures (`[rig]`, sim/rig.py, with sources): J_e = 0.5 kg m^2 for the 6.4 L V8 with its
flywheel, J_d = 0.7 kg m^2 for an AC dyno of the 300-400 kW class, a 4 Hz critically damped
speed loop, torque rise 3000 N m/s and fall 10000 N m/s, tau_e 0.3 s (EngineParams).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from idhil.sim.table import UniformTable


@dataclass(frozen=True, slots=True)
class DynoParams:
    engine_inertia_kg_m2: float = 0.5
    dyno_inertia_kg_m2: float = 0.7
    speed_loop_hz: float = 4.0  # closed-loop natural frequency of the PI speed loop
    speed_loop_damping: float = 1.0
    speed_ramp_rad_s2: float = 160.0  # the dyno's set-point ramp
    torque_tau_s: float = 0.3  # engine torque lag (turbocharger, fuel path)
    torque_rise_nm_s: float = 3000.0  # the ECU's torque ramp, up
    torque_fall_nm_s: float = 10000.0  # and down

    @property
    def inertia_kg_m2(self) -> float:
        return self.engine_inertia_kg_m2 + self.dyno_inertia_kg_m2

    def gains(self) -> tuple[float, float]:
        """(Kp in N m s/rad, Ki in N m/rad) of the speed loop."""
        wn = 2.0 * math.pi * self.speed_loop_hz
        j = self.inertia_kg_m2
        return 2.0 * self.speed_loop_damping * wn * j, wn * wn * j

    def step_overshoot(self) -> float:
        """Overshoot of the shaft speed after an unramped set-point step, as a fraction of
        the step: the closed loop is (2 zeta w_n s + w_n^2) / (s^2 + 2 zeta w_n s + w_n^2),
        whose zero lifts the response above that of a plain second-order system
        (e^-2 = 13.5 % at zeta = 1)."""
        from scipy import signal  # here, not at the top: loading a config needs no scipy

        wn = 2.0 * math.pi * self.speed_loop_hz
        z = self.speed_loop_damping
        t = np.linspace(0.0, 20.0 / wn, 4001)
        _, y = signal.step(([2.0 * z * wn, wn * wn], [1.0, 2.0 * z * wn, wn * wn]), T=t)
        return float(y.max() - 1.0)


@dataclass(slots=True)
class BedState:
    speed_rad_s: float  # the shaft
    integral_nm: float  # q: the speed loop's integral term (the dyno's steady absorbing torque)
    torque_nm: float  # the engine's brake torque
    command_nm: float  # the engine's torque command after the ECU's ramp limiter
    speed_ref_rad_s: float  # the dyno's ramped set point
    full_load_nm: float  # the full-load curve at the shaft's speed (the command's limit)


class Dynamometer:
    """The test bed's exact per-period update for one control period dt (module docstring)."""

    def __init__(self, p: DynoParams, dt: float, full_load: UniformTable) -> None:
        from scipy.linalg import expm  # lazily: `idhil estop` loads DynoParams, not the model

        self.params, self.dt, self.full_load = p, dt, full_load
        j, je = p.inertia_kg_m2, p.engine_inertia_kg_m2
        self.kp, self.ki = p.gains()
        self.engine_share = je / j  # J_e / J: T_f = T_e - (J_e/J)(T_e - T_d)
        kp, ki, tau = self.kp, self.ki, p.torque_tau_s
        a = np.array([[-kp / j, -1.0 / j, 1.0 / j], [ki, 0.0, 0.0], [0.0, 0.0, -1.0 / tau]])
        b = np.array([[kp / j, 0.0], [-ki, 0.0], [0.0, 1.0 / tau]])
        aug = np.zeros((5, 5))
        aug[:3, :3], aug[:3, 3:] = a, b
        m = expm(aug * dt)
        phi, gam = m[:3, :3], m[:3, 3:]
        # Plain floats in one tuple: the step runs millions of times (no numpy per step,
        # one unpacking instead of a dozen attribute loads). T_e's row is the lag alone.
        self.coef = (
            *phi[0].tolist(), *gam[0].tolist(), *phi[1].tolist(), *gam[1].tolist(),
            float(phi[2, 2]), float(gam[2, 1]),
            p.speed_ramp_rad_s2 * dt, p.torque_rise_nm_s * dt, p.torque_fall_nm_s * dt,
        )

    def initial_state(
        self, speed_rad_s: float, torque_cmd_nm: float, scale: float = 1.0
    ) -> BedState:
        """Steady at `speed_rad_s` under the command `torque_cmd_nm`: the engine gives and
        the dyno absorbs scale x that torque."""
        t = scale * torque_cmd_nm
        fl = self.full_load.at(speed_rad_s)
        return BedState(speed_rad_s, t, t, torque_cmd_nm, speed_rad_s, fl)

    def dyno_torque(self, s: BedState) -> float:
        """T_d, N m (positive: absorbing)."""
        return s.integral_nm + self.kp * (s.speed_rad_s - s.speed_ref_rad_s)

    def flange_torque(self, s: BedState) -> float:
        """T_f, N m: what the torque flange between engine and dyno measures now."""
        t = s.torque_nm
        return t - self.engine_share * (t - self.dyno_torque(s))

    def step(
        self, s: BedState, speed_set_rad_s: float, torque_cmd_nm: float, scale: float = 1.0
    ) -> BedState:
        """One control period with the host's set points held: speed set point (rad/s) to
        the dyno, torque command (N m) to the engine; `scale`: the run's engine torque scale."""
        (a00, a01, a02, b00, b01, a10, a11, a12, b10, b11, a22, b21, ramp, rise,
         fall) = self.coef
        w, r = s.speed_rad_s, s.speed_ref_rad_s
        d = speed_set_rad_s - r
        r += ramp if d > ramp else (-ramp if d < -ramp else d)
        t_max = s.full_load_nm
        cmd = 0.0 if torque_cmd_nm < 0.0 else (t_max if torque_cmd_nm > t_max else torque_cmd_nm)
        c = s.command_nm
        d = cmd - c
        c += rise if d > rise else (-fall if d < -fall else d)
        target = scale * c
        q, t = s.integral_nm, s.torque_nm
        w1 = a00 * w + a01 * q + a02 * t + b00 * r + b01 * target
        q1 = a10 * w + a11 * q + a12 * t + b10 * r + b11 * target
        t1 = a22 * t + b21 * target
        if w1 < 0.0:  # at rest: the shaft does not turn backwards, the dyno holds the engine
            w1, q1 = 0.0, t1
        fl = self.full_load.at(w1)
        if t1 > scale * fl:
            t1 = scale * fl
        return BedState(w1, q1, t1, c, r, fl)
