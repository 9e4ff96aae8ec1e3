"""The fixed-seed figures of tests/data/pins.json, recomputed: a change that only moves
code must leave them bit for bit unchanged (`python tests/pins.py` rewrites them when a
change is meant to alter the numbers, and the commit says why)."""

import json

import pins


def test_short_run_and_refinement_rows_are_unchanged():
    assert pins.short_run() == json.loads(pins.PINS.read_text())["short_run"]


def test_hover_checks_of_the_shipped_policies_are_unchanged():
    assert pins.hover_checks() == json.loads(pins.PINS.read_text())["hover_checks"]
