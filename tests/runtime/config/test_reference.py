"""The configuration reference of the docs is generated, and what it and `idhil config
default` print is the rule, the unit and the source of each key, never a measurement."""

from __future__ import annotations

import re
from pathlib import Path

from idhil.runtime.config.commented import field_docs
from idhil.runtime.config.reference import reference
from tests.runtime.config.test_commented import config_classes

ROOT = Path(__file__).resolve().parents[3]

# What a measurement reads like: the word, a bench script, a before -> after of numbers, a
# seed, a result in percent, a pointer into the README's old benchmark section.
MEASUREMENT = {
    "the word 'measured'": re.compile(r"\bmeasured\b(?! (power|speed|torque|value|cell|P_gen))",
                                      re.IGNORECASE),
    "a bench script": re.compile(r"\bbench/"),
    "a before -> after of numbers": re.compile(r"\d\s*(%|kW|W|ms|x)?\s*->\s*-?\d"),
    "a seed's result": re.compile(r"\bseeds? \d"),
    "a result in percent": re.compile(r"\d\s*%\s*(down|up|better|worse|lower|higher)"),
    "the README": re.compile(r"\bREADME\b"),
}


def test_the_committed_configuration_page_is_what_the_generator_makes():
    page = ROOT / "docs" / "configuration.md"
    assert page.read_text(encoding="utf-8") == reference(), (
        "docs/configuration.md is stale: python -m idhil.runtime.config.reference "
        "> docs/configuration.md")


def test_the_configuration_page_has_every_key_with_the_text_config_default_prints():
    page = reference()
    for cls in config_classes():
        for key, text in field_docs(cls).items():
            assert re.search(rf"[`\[.]{re.escape(key)}[`\].]", page), (
                f"{cls.__name__}.{key} is not on the configuration page")
            # (a section's text starts its paragraph with a capital)
            assert text[1:].replace("|", "\\|") in page, f"{cls.__name__}.{key}: its text differs"


def test_no_config_comment_holds_a_measurement():
    found = []
    for cls in sorted(config_classes(), key=lambda c: c.__name__):
        for key, text in field_docs(cls).items():
            found += [f"{cls.__name__}.{key}: {what}: {text}"
                      for what, pattern in MEASUREMENT.items() if pattern.search(text)]
    assert not found, "measurements belong in docs/decisions.md:\n" + "\n".join(found)


def test_the_measurement_check_would_catch_the_diary_it_replaced():
    diary = ("Default: 0.5, measured on bench/fidelity.py's scenarios (seeds 1-3): "
             "E 1.08 -> 0.88, battery power 89 -> 91 % down (README \"Benchmarks\").")
    assert all(p.search(diary) for p in MEASUREMENT.values())
    rule = ("[s] the time constant of the low-pass through which the battery command reads "
            "the generator's measured power. Default: 15 ms, above the loop's 2.5-4 Hz band; "
            "see docs/decisions.md#command-filter.")
    assert not any(p.search(rule) for p in MEASUREMENT.values())
