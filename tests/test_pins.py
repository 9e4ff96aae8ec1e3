"""The fixed-seed figures of tests/data/pins.json, recomputed: a change that only moves
code must leave them bit for bit unchanged (`python tests/pins.py` rewrites them when a
change is meant to alter the numbers, and the commit says why). The short run's rows are
compared in tests/test_refine.py, whose refinement test reads that same run's files. One set
per kind of machine (`pins.machine()` for the short run, `pins.blas_machine()` for the hover checks):
the last bits depend on the vector instructions of what computes them."""

import json

import pins
import pytest


def test_hover_checks_of_the_shipped_policies_are_unchanged():
    pins.check("hover_checks", pins.hover_checks())


def test_pins_are_one_set_per_machine_and_the_check_tells_bits_from_rounding(monkeypatch):
    """Each recorded set holds both sections; the check is exact on a recorded machine and to
    UNRECORDED_RTOL elsewhere, and fails on a figure beyond it or a changed count."""
    sets = pins.recorded()
    assert {"x86_64-v3", "x86_64-v4"} <= set(sets)
    assert all(set(figures) == {"short_run", "hover_checks"} for figures in sets.values())
    # the hover check's pinned figures are the ones recorded, on every machine
    assert all(set(policy) == set(pins.HOVER_CHECK_FIGURES) for figures in sets.values()
               for policy in figures["hover_checks"].values())
    want = sets["x86_64-v4"]["hover_checks"]
    rounded = json.loads(json.dumps(want))
    rounded["paper_hover"]["rmse_worst"] = repr(float(want["paper_hover"]["rmse_worst"]) * (1 + 1e-6))
    monkeypatch.setitem(pins.SECTION_MACHINE, "hover_checks", lambda: "x86_64-v4")
    pins.check("hover_checks", want)
    with pytest.raises(AssertionError, match="not the figures pinned for x86_64-v4"):
        pins.check("hover_checks", rounded)  # a recorded machine: bits
    monkeypatch.setitem(pins.SECTION_MACHINE, "hover_checks", lambda: "riscv64")
    with pytest.warns(UserWarning, match=r"no pins recorded for this machine \(riscv64\)"):
        pins.check("hover_checks", rounded)  # elsewhere: rounding passes ...
    for name, value in (("rmse_worst", repr(float(want["paper_hover"]["rmse_worst"]) * 1.01)), ("crashes", "1")):
        wrong = json.loads(json.dumps(want))
        wrong["paper_hover"][name] = value
        with pytest.warns(UserWarning), pytest.raises(AssertionError, match=f"paper_hover/{name}"):
            pins.check("hover_checks", wrong)  # ... and a real change does not


def test_the_hover_checks_are_keyed_by_the_kernel_openblas_runs(monkeypatch):
    """blas_machine(): the level of OpenBLAS's kernel by the core name threadpoolctl reports (an AVX-512
    CPU can run the AVX2 Haswell kernel), the bare architecture for an unknown or absent OpenBLAS."""
    import threadpoolctl

    monkeypatch.setattr(pins.platform, "machine", lambda: "x86_64")
    for core, key in (("SkylakeX", "x86_64-v4"), ("Haswell", "x86_64-v3"), ("Zen", "x86_64-v3"),
                      ("Prescott", "x86_64")):
        monkeypatch.setattr(threadpoolctl, "threadpool_info",
                            lambda core=core: [{"internal_api": "openblas", "architecture": core}])
        assert pins.blas_machine() == key, core
    monkeypatch.setattr(threadpoolctl, "threadpool_info", lambda: [{"internal_api": "mkl"}])
    assert pins.blas_machine() == "x86_64"
    assert pins.SECTION_MACHINE == {"short_run": pins.machine, "hover_checks": pins.blas_machine}
