"""What a campaign's riders learn towards: the forecast riding along P_batt_des learns the
sender's innovation H steps on in full, and its own error at a share that falls with the
forecast's horizon beyond ilc.forecast_error_horizon_ms."""

from dataclasses import replace

import numpy as np
import pytest

from idhil.runtime.campaign.campaign import Campaign
from idhil.runtime.campaign.learning import forecast_share, forecast_target
from idhil.runtime.config import schema as config

DT = 0.01


def _ilc(horizon_ms: float) -> config.IlcConfig:
    return replace(config.default().ilc, forecast_error_horizon_ms=horizon_ms)


def test_the_forecast_error_is_learned_in_full_up_to_the_reference_horizon():
    assert forecast_share(_ilc(110.0), 9, DT) == 1.0  # the 70 ms default: 90 ms ahead
    assert forecast_share(_ilc(110.0), 11, DT) == 1.0
    assert forecast_share(_ilc(110.0), 30, DT) == pytest.approx(np.sqrt(110 / 300))
    assert forecast_share(_ilc(110.0), 51, DT) == pytest.approx(np.sqrt(110 / 510))
    assert forecast_share(_ilc(0.0), 51, DT) == 1.0  # 0: the link's gain at every horizon


def test_the_target_is_the_forecast_itself_at_a_full_share():
    rng = np.random.default_rng(3)
    f, f_hat, x, x_hat = (rng.normal(size=200) for _ in range(4))
    assert np.allclose(forecast_target(f, f_hat, x, x_hat, 7, 1.0), f)


def test_without_its_own_error_the_forecast_follows_the_sender_h_steps_on():
    # share 0: the forecast's innovation is taken as the sender's innovation H steps on,
    # held at its last value past the end of the run.
    rng = np.random.default_rng(4)
    f, f_hat, x, x_hat = (rng.normal(size=100) for _ in range(4))
    target = forecast_target(f, f_hat, x, x_hat, 5, 0.0)
    nu = x - x_hat
    assert np.allclose(target[:95] - f_hat[:95], nu[5:])
    assert np.allclose(target[95:] - f_hat[95:], nu[-1])
    half = forecast_target(f, f_hat, x, x_hat, 5, 0.5)
    assert np.allclose(half, 0.5 * (target + f))  # a share is a blend of the two


def _learned_once(delay: str | None, horizon_ms: float) -> dict[str, np.ndarray]:
    cfg = config.with_overrides(config.default(), window=(20.0, 50.0), delay=delay)
    camp = Campaign.in_memory(replace(cfg, ilc=replace(
        cfg.ilc, forecast_error_horizon_ms=horizon_ms)))
    camp.run(0)  # run 0 and what was learned from it
    return {k: camp.states[k].law.arrays["c_hat"]
            for k in ("P_batt_des", "P_batt_des:P_batt_des_forecast")}


def test_over_a_long_horizon_the_share_changes_what_the_forecast_learns_not_its_link():
    rider = "P_batt_des:P_batt_des_forecast"
    share = _learned_once("gamma:mean=280,std=40", 110.0)  # 0.6 of the gain at 290 ms
    full = _learned_once("gamma:mean=280,std=40", 0.0)
    assert np.array_equal(share["P_batt_des"], full["P_batt_des"])
    assert np.max(np.abs(share[rider] - full[rider])) > 100.0  # W


def test_at_the_default_delay_the_forecast_learns_its_error_in_full():
    share, full = _learned_once(None, 110.0), _learned_once(None, 0.0)
    for key, c_hat in share.items():
        assert np.array_equal(c_hat, full[key]), key
