"""The vehicle's forecast of P_batt_des (sent along it for the battery's forecast predictor):
it predicts what the vehicle sends a horizon later better than the value now, expects the
generator to follow its demand (`vehicle_site.forecast_generator_lag_s`) without carrying
the generator's steady gap to its demand into the forecast, nor the noise of the generator's
reading (`vehicle_site.forecast_generator_filter_s`)."""

from dataclasses import replace

import numpy as np
import pytest

from idhil.runtime.campaign.campaign import Campaign
from idhil.runtime.config import schema as config
from idhil.runtime.sites import case_study


def _first_run(lag_s: float):
    """Run 0 over the cycle's first 200 s (stops, accelerations, regeneration, the engine
    switching on: the ratios below are those of the whole cycle within 0.02)."""
    cfg = config.with_overrides(config.default(), window=(0.0, 200.0))
    cfg = replace(cfg, vehicle_site=replace(cfg.vehicle_site, forecast_generator_lag_s=lag_s))
    camp = Campaign.in_memory(config.validate(cfg))
    rec, _ = camp.run_lockstep(0)
    return rec, camp.case.site("vehicle").forecast_steps


def _errors(rec, h: int) -> tuple[float, float]:
    """RMS of (forecast made at k) - (P_batt_des sent at k + h), and of holding the value."""
    sent = rec.coupling["P_batt_des"].sender
    forecast = rec.sites["vehicle"].signal("P_batt_des_forecast")
    ahead = sent[h:]
    return (float(np.sqrt(np.mean((forecast[:-h] - ahead) ** 2))),
            float(np.sqrt(np.mean((sent[:-h] - ahead) ** 2))))


@pytest.fixture(scope="module")
def first_runs():
    return {lag: _first_run(lag) for lag in (0.0, 0.25)}


def test_the_forecast_predicts_the_horizon_far_better_than_the_value_now(first_runs):
    rec, h = first_runs[0.25]
    assert h >= 2
    forecast_err, hold_err = _errors(rec, h)
    assert forecast_err < 0.5 * hold_err


def test_expecting_the_generator_to_follow_its_demand_beats_holding_its_power(first_runs):
    with_lag = _errors(*first_runs[0.25])[0]
    held = _errors(*first_runs[0.0])[0]
    assert with_lag < 0.9 * held


def test_the_generators_steady_gap_to_its_demand_stays_out_of_the_forecast():
    """A steady cruise at 54 kph (hybrid mode: the engine asked for ~40 kW), the generator
    delivering 10 % less than asked: once the demand and the model's lag have settled, the
    forecast is the one that holds the generator's power."""
    cfg = config.default()
    site = case_study.build(cfg).site("vehicle")
    n = 3000
    sites = {lag: type(site)([15.0] * n, site.dt, site.veh, site.drv, site.motor, site.pms,
                             site.regen_fade, site.regen_max, 7, 2, lag)
             for lag in (0.0, 0.25)}
    states = {lag: s.initial_state() for lag, s in sites.items()}
    forecasts: dict[float, list[float]] = {0.0: [], 0.25: []}
    for lag, s in sites.items():
        p_eng = p_batt_des = 0.0
        for k in range(n - 10):
            # One step late, the battery delivers what was asked and the generator 90 % of
            # its demand.
            states[lag], out = s.step(states[lag], k, (0.9 * p_eng, p_batt_des, 0.6))
            p_eng, p_batt_des = out[0], out[1]
            forecasts[lag].append(out[-1])
        assert p_eng > 20e3
    settled = slice(n - 500, None)
    assert np.allclose(forecasts[0.25][settled], forecasts[0.0][settled], rtol=0, atol=50.0)



def _cruise(filter_s: float, noise_w: float, n: int = 3000) -> np.ndarray:
    """Forecasts of a steady cruise at 54 kph whose generator reading (90 % of its demand,
    one step late) carries white noise of noise_w RMS (seeded)."""
    site = case_study.build(config.default()).site("vehicle")
    s = type(site)([15.0] * n, site.dt, site.veh, site.drv, site.motor, site.pms,
                   site.regen_fade, site.regen_max, 7, 2, 0.25, filter_s)
    state = s.initial_state()
    noise = np.random.default_rng(7).normal(0.0, noise_w, n)
    p_eng = p_batt_des = 0.0
    forecasts = []
    for k in range(n - 10):
        state, out = s.step(state, k, (0.9 * p_eng + noise[k], p_batt_des, 0.6))
        p_eng, p_batt_des = out[0], out[1]
        forecasts.append(out[-1])
    return np.asarray(forecasts[-1000:])


def test_the_noise_of_the_generators_reading_is_not_carried_into_the_forecast():
    """A reading's noise does not last the horizon: from step to step, the filtered forecast
    moves less than a third as much as the one that reads it as it is (whose moves are the
    reading's noise), around the same mean."""
    raw, filtered = _cruise(0.0, 300.0), _cruise(0.05, 300.0)
    assert np.std(np.diff(raw)) > 300.0
    assert np.std(np.diff(filtered)) < 0.33 * np.std(np.diff(raw))
    assert abs(np.mean(filtered) - np.mean(raw)) < 50.0


def test_without_noise_the_filter_leaves_a_settled_forecast_as_it_was():
    assert np.allclose(_cruise(0.05, 0.0), _cruise(0.0, 0.0), rtol=0, atol=1.0)
