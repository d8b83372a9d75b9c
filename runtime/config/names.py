"""The names the case study is made of: its sites, its coupling signals and their routes (paper
Fig. 3), and the kinds a config chooses between (learning law, predictor, data plane, overrun
policy). Defined once; the config, the broker's ACL, the sites and the coordinator all read
them here.

A kind is a StrEnum: its members are the strings the TOML holds (config.toml reads and writes
them as they are), and compare equal to them.
"""

from __future__ import annotations

from enum import StrEnum

DEFAULT_CAMPAIGN = "case-study"  # campaign.name when a config names none
SITES = ("vehicle", "engine", "battery")  # the case study's sites (paper Fig. 3)
SIGNALS = ("P_batt_des", "P_eng_dmd", "P_gen", "P_batt")
# Each coupling signal: (sending site, values carried (the first is the signal), receiver).
LINK_ROUTES = {
    "P_eng_dmd": ("vehicle", ("P_eng_dmd",), "engine"),
    # the vehicle's own forecast rides along (runtime.sites.vehicle, links.predictor)
    "P_batt_des": ("vehicle", ("P_batt_des", "P_batt_des_forecast"), "battery"),
    "P_gen": ("engine", ("P_gen",), "vehicle"),
    "P_batt": ("battery", ("P_batt", "SOC"), "vehicle"),
}


class Law(StrEnum):
    """ilc.law: the learning law of a coupling signal."""

    P = "p"  # paper eq. 18
    PD = "pd"  # paper eq. 7
    QL = "ql"  # paper eq. 6, with a zero-phase Q filter
    AGE = "age"  # idhil's age-aware law (ilc.age_aware)


class PredictorSetting(StrEnum):
    """ilc.predictor: what the receivers of the predicted links apply of what they hold."""

    FORECAST = "forecast"
    EXTRAPOLATE = "extrapolate"
    NONE = "none"


class PredictorKind(StrEnum):
    """What a receiver's predictor does (links.predictor): hold the newest sample, or move
    along a line or the sender's forecast."""

    HOLD = "hold"
    EXTRAPOLATE = "extrapolate"
    FORECAST = "forecast"


class DataPlaneKind(StrEnum):
    """realtime.data_plane: how coupling samples travel in real time."""

    MQTT = "mqtt"
    UDP = "udp"


class OverrunPolicy(StrEnum):
    """realtime.overrun: what an overdue step does (clocks.wall_clock)."""

    AUTO = "auto"
    SKIP = "skip"
    STOP = "stop"
    CATCHUP = "catchup"


LAWS = tuple(law.value for law in Law)
