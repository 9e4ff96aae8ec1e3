"""RK4 substep error against the SciPy DOP853 reference (SPEC section 3 accuracy).

For num_substeps in {1, 2, 4, 8}, in float64 and float32, runs the ten SPEC accuracy
cases of tests/reference.py (100 steps = 1 s of the random PWM walk; no failure and each
rotor failed; without and with wind) through `quadjax.sim.dynamics.rk4_step` and reports the
max position error and the max quaternion component error over all steps and cases,
against DOP853 at rtol 1e-10. SPEC tolerance: 1 mm and 1e-3.

    python benchmarks/substep_error.py

prints the table and writes the `substep_error` section of benchmarks/RESULTS.md.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import reference  # noqa: E402
from _report import machine_description, write_section  # noqa: E402

from quadjax.sim import dynamics  # noqa: E402
from quadjax.sim.params import make_params  # noqa: E402

SUBSTEPS = (1, 2, 4, 8)
POS_TOL, QUAT_TOL = 1e-3, 1e-3


@jax.jit
def simulate(params, x0, u, wind, alive):
    def body(x, ui):
        s = dynamics.rk4_step(params, dynamics.QuadState.from_vector(x), ui * params.w_max, wind, alive)
        return s.to_vector(), s.to_vector()

    _, xs = jax.lax.scan(body, x0, u)
    return jnp.concatenate([x0[None], xs], axis=0)


def errors(cases, refs, substeps: int) -> tuple[float, str, float, str]:
    params = make_params(num_substeps=substeps)
    dt = jnp.result_type(float)
    worst_pos, worst_quat = (0.0, ""), (0.0, "")
    for case in cases:
        xs = np.asarray(simulate(params, jnp.asarray(case["x0"], dt), jnp.asarray(case["u"], dt),
                                 jnp.asarray(case["wind"], dt), jnp.asarray(case["alive"], dt)), np.float64)
        ref = refs[case["name"]]
        pos = float(np.max(np.linalg.norm(xs[:, :3] - ref[:, :3], axis=-1)))
        quat = float(np.max(np.abs(xs[:, 3:7] - ref[:, 3:7])))
        worst_pos = max(worst_pos, (pos, case["name"]))
        worst_quat = max(worst_quat, (quat, case["name"]))
    return worst_pos[0], worst_pos[1], worst_quat[0], worst_quat[1]


def main() -> None:
    t0 = time.time()
    cases = reference.accuracy_cases(steps=100)
    P = reference.paper_params()
    refs = {c["name"]: reference.integrate_ivp(c["x0"], c["u"], c["wind"], c["alive"], P) for c in cases}
    t_ref = time.time() - t0

    rows = []
    for precision in ("float64", "float32"):
        with jax.enable_x64(precision == "float64"):
            for n in SUBSTEPS:
                pos, pos_case, quat, quat_case = errors(cases, refs, n)
                ok = "yes" if pos < POS_TOL and quat < QUAT_TOL else "**no**"
                rows.append(f"| {precision} | {n} | {pos:.2e} ({pos_case}) | {quat:.2e} ({quat_case}) | {ok} |")
    default = make_params().num_substeps
    body = "\n".join([
        "## RK4 substep error vs DOP853 (SPEC section 3)",
        "",
        "`python benchmarks/substep_error.py`",
        "",
        f"Machine: {machine_description()}",
        "",
        f"Ten cases ({', '.join(c['name'] for c in cases)}): 100 steps (1 s) of the SPEC random PWM walk "
        "from hover, each compared at every step with SciPy DOP853 at rtol 1e-10 "
        "(tests/reference.py). Max over steps and cases; the worst case in brackets. "
        f"SPEC tolerance 1 mm and 1e-3; library default num_substeps = {default}.",
        "",
        "| precision | num_substeps | max position error (m) | max quaternion error | within SPEC |",
        "|---|---|---|---|---|",
        *rows,
        "",
        f"Reference trajectories took {t_ref:.1f} s; total {time.time() - t0:.1f} s.",
    ])
    print(body)
    write_section("substep_error", body)


if __name__ == "__main__":
    main()
