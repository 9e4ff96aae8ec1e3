"""The fixed-seed figures of tests/data/pins.json, recomputed: a change that only moves
code must leave them bit for bit unchanged (`python tests/pins.py` rewrites them when a
change is meant to alter the numbers, and the commit says why). The short run's rows are
compared in tests/test_refine.py, whose refinement test reads that same run's files."""

import json

import pins


def test_hover_checks_of_the_shipped_policies_are_unchanged():
    assert pins.hover_checks() == json.loads(pins.PINS.read_text())["hover_checks"]
