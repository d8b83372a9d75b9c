"""The corrections a receiver applies, from its learned feedforward and its predictor.

The receiver applies prediction(samples) + u, and u is what the same prediction misses of the
learned trajectories (ilc.feedforward): u(k) = c_hat(k) - prediction(c_hat)(k) + w(k). Here
are both halves of that in one place: per step for a real-time receiver (`at_step`) and for a
whole lockstep run from its schedule (`for_run`); the two agree exactly.

A link carries its coupling value first and may carry more (SOC beside P_batt, the sender's
forecast beside P_batt_des); each has its own learned feedforward ("link:value"). With an
extrapolating predictor every value is extrapolated from the sample before; with a forecast
predictor the coupling value moves towards the forecast riding along and the others are held.

The prediction of the learned trajectory needs the learned second point too. For a forecast
with no learned trajectory of its own it is c_hat(j + horizon): the forecast is the sender's
estimate of what it will send `horizon` steps after j, and c_hat is what it sent there in
earlier runs. The prediction of c_hat is then the line from c_hat(j) to c_hat(j + horizon),
the same interpolation the receiver makes of the samples; what the forecast misses of the
sender's next run is left to the residual (w) and to the next run's c_hat.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from idhil.ilc.feedforward import AgeAware, Feedforward
from idhil.runtime.config.names import PredictorKind
from idhil.runtime.links.predictor import HOLD, Predictor, apply
from idhil.runtime.links.schedule import LinkSchedule
from idhil.runtime.links.spec import LinkSpec


def key(ln: LinkSpec, i: int) -> str:
    """The feedforward key of value i of a link: its name for the coupling value."""
    return ln.name if i == 0 else f"{ln.name}:{ln.values[i]}"


def second_point(ln: LinkSpec, p: Predictor, i: int) -> tuple[str, int]:
    """Where value i's prediction takes R from: ("prev", i) the same value of the sample before,
    ("this", f) value f of the same sample (the forecast), or ("none", i) held as it is."""
    if p.kind == PredictorKind.EXTRAPOLATE:
        return "prev", i
    if p.kind == PredictorKind.FORECAST:
        return ("this", ln.values.index(p.forecast)) if i == 0 else ("none", i)
    return "none", i


# Twin of for_run() (whole run, lockstep): tests/runtime/links/test_corrections.py agrees.
def at_step(
    ln: LinkSpec, p: Predictor, weight: float, values: Sequence[float],
    prev_values: Sequence[float], j: int, jp: int, k: int,
    feedforward: Mapping[str, Feedforward],
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(applied values, corrections) of one link at step k (a real-time receiver)."""
    applied, corr = [], []
    for i, v in enumerate(values):
        where, r = second_point(ln, p, i)
        w = 0.0 if where == "none" else weight
        other = prev_values[r] if where == "prev" else values[r]
        ff = feedforward.get(key(ln, i))
        u = 0.0
        if isinstance(ff, AgeAware):
            hat_j = ff.value_at(j)
            src, at = _second_learned(ln, p, feedforward, ff, where, r)
            hat_r = src.value_at(jp if where == "prev" else j + at)
            u = ff.correction(k, apply(hat_j, w, hat_r))
        elif ff is not None:
            u = ff.correction(k)
        applied.append(apply(v, w, other) + u)
        corr.append(u)
    return tuple(applied), tuple(corr)


# Twin of at_step() (per step, real time): tests/runtime/links/test_corrections.py agrees.
def for_run(
    links: Sequence[LinkSpec], schedules: Mapping[str, LinkSchedule],
    feedforward: Mapping[str, Feedforward], predictors: Mapping[str, Predictor],
) -> dict[str, np.ndarray]:
    """u(k) of every learned value of every link for a lockstep run (by feedforward key)."""
    out: dict[str, np.ndarray] = {}
    for ln in links:
        sc = schedules[ln.name]
        p = predictors.get(ln.name, HOLD)
        j, jp = sc.held, sc.previous()
        weights = p.weights(j, jp)
        for i in range(len(ln.values)):
            ff = feedforward.get(key(ln, i))
            if ff is None:
                continue
            if not isinstance(ff, AgeAware):
                out[key(ln, i)] = ff.trajectory(np.zeros(sc.steps))
                continue
            where, r = second_point(ln, p, i)
            w = np.zeros(sc.steps) if where == "none" else weights
            src, at = _second_learned(ln, p, feedforward, ff, where, r)
            other = src.values_at(jp if where == "prev" else np.where(j >= 0, j + at, -1))
            hat_j = ff.values_at(j)
            out[key(ln, i)] = ff.trajectory(hat_j + w * (other - hat_j))
    return out


def _second_learned(ln: LinkSpec, p: Predictor, feedforward: Mapping[str, Feedforward],
                    ff: AgeAware, where: str, r: int) -> tuple[AgeAware, int]:
    """(learned trajectory, step offset) the prediction's second point of c_hat comes from:
    the riding value's own, or c_hat itself `horizon` steps on (module docstring)."""
    if where == "this":
        other = feedforward.get(key(ln, r))
        if isinstance(other, AgeAware):
            return other, 0
        return ff, p.horizon
    return ff, 0
