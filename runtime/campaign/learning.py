"""Learners for a campaign, built from the [ilc] config: which signals, which law, which gains.

Beside the coupling signals' learners, `riders` learns the trajectory of each value riding
along a learned coupling signal that matters at the receiver: one its site takes as an input
(SOC beside P_batt: held as it is, a 70 ms old SOC shifts the PMS's EV/HEV switch by steps),
so that it is corrected as faithfully as the signal, and one a predictor takes its second
point from (the sender's forecast beside P_batt_des), whose learned trajectory the
correction needs (links.corrections). A rider learns only the sender's trajectory (no
residual, no Q-filter), with its link's per-frequency gain (the campaign passes it along: the
receiver predicts the signal's innovation from the forecast's, which holds only while the
same share of each is learned: docs/decisions.md#rider-gain), is not part of E, and is
rolled back with its link's learner.

The forecast's rider splits its innovation nu_f = f - f_hat in two (`forecast_target`): the
sender's own innovation H steps on, nu(k + H) (what the forecast is a forecast of), learned
at the link's gain like the link itself, and the forecast's error nu_f(k) - nu(k + H),
learned at a share of it (`forecast_share`). The forecast assumes the receiver delivers at
once what the sender asks; over a long horizon it errs with the receiver's own error, which
the learning is removing run after run, so learning that error in full corrects the next
run for an error it no longer has (docs/decisions.md#forecast-error-share).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import replace

import numpy as np

from idhil.ilc.age_aware import AgeAwareLaw
from idhil.ilc.law import Law
from idhil.ilc.learner import Guard, Learner
from idhil.ilc.ql_law import QLLaw
from idhil.runtime.config.schema import IlcConfig
from idhil.runtime.links import corrections
from idhil.runtime.links.predictor import Predictor
from idhil.runtime.links.spec import LinkSpec


def law_for(ilc: IlcConfig, signal: str, dt: float) -> Law:
    o = ilc.override.get(signal)
    merged = ilc
    if o is not None:
        merged = replace(ilc, **{k: v for k, v in vars(o).items() if v is not None})
    name = merged.law
    if name == "age":
        return AgeAwareLaw(merged.residual_kp, merged.sender_gain, merged.q_cutoff_hz, dt,
                           merged.adaptive_gain, merged.noise_aware, merged.first_gain)
    if name == "p":
        return QLLaw(merged.kp, dt=dt, name="p")
    if name == "pd":
        return QLLaw(merged.kp, merged.kd, dt=dt, name="pd")
    return QLLaw(merged.kp, merged.kd, merged.lead_steps, merged.q_cutoff_hz, dt, name="ql")


def guard_for(ilc: IlcConfig) -> Guard:
    """The guard of every learner and rider, from [ilc]."""
    return Guard(ilc.guard_margin, ilc.guard_gain_factor, ilc.guard_internet_margin)


def learners(ilc: IlcConfig, dt: float) -> dict[str, Learner]:
    guard = guard_for(ilc)
    return {s: Learner(s, law_for(ilc, s, dt), guard) for s in ilc.signals}


def riders(ilc: IlcConfig, dt: float, links: tuple[LinkSpec, ...],
           predictors: Mapping[str, Predictor],
           inputs: Mapping[str, tuple[str, ...]]) -> dict[str, Learner]:
    """A trajectory learner ("link:value") per riding value of a learned link that its
    receiver takes as an input (`inputs`: each site's input names) or its predictor uses."""
    guard = guard_for(ilc)
    out: dict[str, Learner] = {}
    for ln in links:
        if ln.name not in ilc.signals:
            continue
        law = law_for(ilc, ln.name, dt)
        if not isinstance(law, AgeAwareLaw):
            continue  # an additive law learns the error the prediction leaves as it is
        p = predictors.get(ln.name)
        forecast = p.forecast if p is not None and p.kind == "forecast" else ""
        for i, value in enumerate(ln.values[1:], start=1):
            if value in inputs.get(ln.receiver, ()) or value == forecast:
                key = corrections.key(ln, i)
                rider = AgeAwareLaw(0.0, law.sender_gain, 0.0, dt, law.adaptive,
                                    law.noise_aware, law.first_gain)
                out[key] = Learner(key, rider, guard)
    return out


def forecast_share(ilc: IlcConfig, horizon_steps: int, dt: float) -> float:
    """The share of the link's gain at which a forecast's own error is learned: 1 up to
    `ilc.forecast_error_horizon_ms`, sqrt(that / horizon) beyond (module docstring)."""
    reference_s = ilc.forecast_error_horizon_ms * 1e-3
    horizon_s = horizon_steps * dt
    if reference_s <= 0.0 or horizon_s <= reference_s:
        return 1.0
    return math.sqrt(reference_s / horizon_s)


def forecast_target(forecast: np.ndarray, forecast_hat: np.ndarray, sender: np.ndarray,
                    sender_hat: np.ndarray, horizon_steps: int, share: float) -> np.ndarray:
    """What the forecast's rider learns towards, so that it learns the sender's innovation H
    steps on in full and the forecast's own error at `share` (module docstring): with
    nu = sender - sender_hat and the hats those the run applied,
        f_hat + nu(k + H) + share (f - f_hat - nu(k + H)),
    nu held at its last value past the end of the run. share 1 gives f itself."""
    n = forecast.size
    ahead = np.minimum(np.arange(n) + horizon_steps, n - 1)
    nu_ahead = (sender - sender_hat[:n])[ahead]
    f_hat = forecast_hat[:n]
    return f_hat + nu_ahead + share * (forecast - f_hat - nu_ahead)
