"""The names the case study is made of: its sites, its coupling signals and their routes (paper
Fig. 3), and the learning laws. Defined once; the config, the broker's ACL, the sites and the
coordinator all read them here."""

from __future__ import annotations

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
LAWS = ("p", "pd", "ql", "age")
