"""The error no law can learn away: a campaign's estimate of its floor, from its own runs.

On a rig, the coupling error of run m is e^m = (what repeats) + (what does not): sensor
noise, the run's own start SOC, temperature and engine. A law can cancel only what repeats;
what does not is different in every run and stays. Two successive complete runs m' < m
differ by what does not repeat (twice its power) and by what learning changed. The
non-repeatable error of run m is what the difference of the two senders' values makes
through run m's own link, the way the receiver takes samples (its held step tags, its
predictor):

    D(k) = d(k) - pred_d(k),   d = c^m - c^{m'} (each value the link carries)

with pred_d the receiver's prediction applied to d (links.predictor: d(j) for a holding
receiver). ||D|| / sqrt(2) is the non-repeatable error's norm plus what learning changed
between the two runs: an upper bound, tight once the campaign has converged; a campaign
keeps the smallest. It uses nothing but the runs' records, as on a rig, where there is no
noise-free reference to compare with.

`floor_ratio` is that floor on the scale of E/E^0 (eq. 2-3 with the baseline's weights).

The same reasoning bounds what any law can do to a deviation from the zero-delay reference
(a simulation's figure: on a rig there is no reference). Runs made with one and the same
feedforward deviate by d^m = r + n^m, r what the trajectory leaves that repeats, n^m what
the run's own noise and variation make of the delay; the RMS of (d^a - d^b) / sqrt(2) over
pairs of such runs is that of n, which no feedforward trajectory can cancel (it is added to
what the loop does with the noise, not to the noise; exactly so where the loop is linear
about its trajectory, to first order where the PMS switches): `deviation_floor`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from itertools import combinations

import numpy as np

from idhil.runtime.links import corrections
from idhil.runtime.links.predictor import HOLD, Predictor
from idhil.runtime.links.schedule import previous_of
from idhil.runtime.links.spec import LinkSpec


def floor_norm(
    ln: LinkSpec, p: Predictor | None, age: np.ndarray, now: Mapping[str, np.ndarray],
    before: Mapping[str, np.ndarray],
) -> float:
    """||D|| / sqrt(2) of one link (module docstring): `now` and `before` the senders'
    values of two runs by name (the coupling value, and what rides along), `age` run
    now's ages of the held samples."""
    n = age.size
    held = np.arange(n) - np.asarray(age, dtype=np.int64)
    held = np.where(held < 0, -1, held)
    p = p or HOLD
    d = [np.asarray(now[v], float) - np.asarray(before[v], float) if v in now and v in before
         else np.zeros(n) for v in ln.values]
    ext0 = np.append(d[0], 0.0)  # slot -1: before the first sample, both runs held the rest
    dj = ext0[held]
    pred = dj
    if p.active:
        prev = previous_of(held)
        where, r = corrections.second_point(ln, p, 0)
        ext_r = np.append(d[r], 0.0)
        other = ext_r[prev] if where == "prev" else ext_r[held]
        pred = dj + p.weights(held, prev) * (other - dj)
    return float(np.linalg.norm(d[0] - pred)) / math.sqrt(2.0)


def ratio(floor_norms: Mapping[str, float], baseline_norms: Mapping[str, float]) -> float:
    """The floor on E/E^0's scale: eq. 2 of the floor norms with eq. 3's weights, over the
    signals E is formed of (those with a baseline error)."""
    measured = {s: n0 for s, n0 in baseline_norms.items() if n0 > 0.0 and s in floor_norms}
    if not measured:
        return float("nan")
    e = math.sqrt(sum((floor_norms[s] / n0) ** 2 for s, n0 in measured.items()))
    return e / math.sqrt(len(measured))


def deviation_floor(runs: Sequence[Mapping[str, np.ndarray]]) -> dict[str, float]:
    """Per key, the RMS of the non-repeatable part of a deviation (module docstring): the
    root of the mean over pairs of `runs` (two or more runs of the same feedforward, each
    its deviation from its own zero-delay reference, step by step) of the mean square of
    (d^a - d^b) / sqrt(2), over the steps where both are finite; keys every run has."""
    if len(runs) < 2:
        raise ValueError("the floor of a deviation needs two or more runs")
    keys = [k for k in runs[0] if all(k in r for r in runs)]
    out = {}
    for k in keys:
        pairs = []
        for a, b in combinations(runs, 2):
            n = min(a[k].size, b[k].size)
            d = np.asarray(a[k][:n], float) - np.asarray(b[k][:n], float)
            d = d[np.isfinite(d)]
            pairs.append(float(np.mean(d**2)) / 2.0 if d.size else 0.0)
        out[k] = math.sqrt(float(np.mean(pairs)))
    return out
