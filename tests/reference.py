"""Independent float64 NumPy/SciPy reference of SPEC section 3 (test oracle).

Written from SPEC.md alone, in plain vector NumPy, sharing no code with
`quadjax.sim.dynamics`. The state vector is `[p(3), q(4), v(3), omega(3), w(4), dw(4)]`.
Parameters come in as a plain dict (`paper_params()`), so no quadjax object is used.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

SPIN = np.array([-1.0, 1.0, -1.0, 1.0])  # reaction torque sign about body z per rotor


def paper_params(**overrides) -> dict:
    """SPEC section 2 table (preset `paper`)."""
    p = dict(m=1.2, g=9.81, dxm=0.16, dym=0.16, I=np.array([0.0123, 0.0123, 0.0123]), Ir=2.7e-5,
             kT=1.076e-5, kQ=1.632e-7, w_max=900.0, w_min=0.0, Cd=0.1, k_yaw=4.5e-4,
             tau=0.015, zeta=1.0, dt=0.01)
    p.update(overrides)
    return p


def rotation(q: np.ndarray) -> np.ndarray:
    """R(q), scalar-first unit quaternion, body -> world."""
    w, x, y, z = q
    return np.array([
        [w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z],
    ])


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a0, av = a[0], a[1:]
    b0, bv = b[0], b[1:]
    return np.concatenate([[a0 * b0 - av @ bv], a0 * bv + b0 * av + np.cross(av, bv)])


def derivative(x: np.ndarray, w_cmd: np.ndarray, wind: np.ndarray, alive: np.ndarray, P: dict) -> np.ndarray:
    q, v, om, w, dw = x[3:7], x[7:10], x[10:13], x[13:17], x[17:21]
    wc = np.clip(w, P["w_min"], P["w_max"]) * alive
    T = P["kT"] * wc**2
    Q = P["kQ"] * wc**2
    R = rotation(q / np.linalg.norm(q))
    a = v - wind
    dv = np.array([0, 0, P["g"]]) - (T.sum() * R[:, 2] + P["Cd"] * a * np.abs(a)) / P["m"]
    M = np.array([
        P["dym"] * (T[0] - T[1] - T[2] + T[3]),
        P["dxm"] * (T[0] + T[1] - T[2] - T[3]),
        SPIN @ Q - P["k_yaw"] * om[2] * abs(om[2]),
    ])
    inertia = P["I"]
    W = wc[0] - wc[1] + wc[2] - wc[3]
    gyro = P["Ir"] * W * np.array([-om[1], om[0], 0.0])
    dom = (M - np.cross(om, inertia * om) + gyro) / inertia
    dq = 0.5 * quat_mul(q, np.concatenate([[0.0], om]))
    ddw = (w_cmd - w - 2 * P["zeta"] * P["tau"] * dw) / P["tau"] ** 2
    return np.concatenate([v, dq, dv, dom, dw * alive, ddw * alive])


def step_ivp(x: np.ndarray, w_cmd: np.ndarray, wind: np.ndarray, alive: np.ndarray, P: dict,
             rtol: float = 1e-10) -> np.ndarray:
    """One control period with the command held, by adaptive DOP853."""
    sol = solve_ivp(lambda t, y: derivative(y, w_cmd, wind, alive, P), (0.0, P["dt"]), x,
                    method="DOP853", rtol=rtol, atol=rtol * 1e-2)
    y = sol.y[:, -1].copy()
    y[3:7] /= np.linalg.norm(y[3:7])
    return y


def step_rk4(x: np.ndarray, w_cmd: np.ndarray, wind: np.ndarray, alive: np.ndarray, P: dict,
             substeps: int = 4) -> np.ndarray:
    """One control period by fixed-step RK4 (for the NumPy speed baseline)."""
    h = P["dt"] / substeps
    for _ in range(substeps):
        k1 = derivative(x, w_cmd, wind, alive, P)
        k2 = derivative(x + 0.5 * h * k1, w_cmd, wind, alive, P)
        k3 = derivative(x + 0.5 * h * k2, w_cmd, wind, alive, P)
        k4 = derivative(x + h * k3, w_cmd, wind, alive, P)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        x[3:7] /= np.linalg.norm(x[3:7])
    return x


def hover(P: dict, alive: np.ndarray) -> np.ndarray:
    w_h = np.sqrt(P["m"] * P["g"] / (4 * P["kT"]))
    x = np.zeros(21)
    x[3] = 1.0
    x[13:17] = w_h * alive
    return x


def random_walk_commands(rng: np.random.Generator, steps: int, alive: np.ndarray, P: dict) -> np.ndarray:
    """SPEC section 3 test input: u <- clip(u + 0.05 U(-1, 1), 0, 1) from u_h; (steps, 4) PWM."""
    u = np.full(4, np.sqrt(P["m"] * P["g"] / (4 * P["kT"])) / P["w_max"]) * alive
    out = []
    for _ in range(steps):
        u = np.clip(u + 0.05 * rng.uniform(-1, 1, 4), 0, 1) * alive
        out.append(u.copy())
    return np.array(out)


# --- Added for the accuracy tests and benchmarks/substep_error.py -------------------------

SPEC_WIND = np.array([2.0, -1.0, 0.5])
"""Constant wind (world NED, m/s) of the 'with wind' accuracy cases."""


def integrate_ivp(x0: np.ndarray, u: np.ndarray, wind: np.ndarray, alive: np.ndarray, P: dict,
                  rtol: float = 1e-10) -> np.ndarray:
    """States (T+1, 21) under PWM commands u (T, 4), each held for one step, by `step_ivp`."""
    xs = [np.asarray(x0, float)]
    for ut in u:
        xs.append(step_ivp(xs[-1], ut * P["w_max"], wind, alive, P, rtol=rtol))
    return np.array(xs)


def accuracy_cases(steps: int = 100) -> list[dict]:
    """SPEC section 3 accuracy cases: no failure and each rotor failed, without and with
    wind; `steps` steps of the random PWM walk (fixed seeds). Each dict holds name,
    failed (1..4 or -1), alive (4,), wind (3,), x0 (21,) and u (steps, 4)."""
    P = paper_params()
    cases = []
    for seed, failed in enumerate((-1, 1, 2, 3, 4)):
        alive = np.ones(4)
        if failed > 0:
            alive[failed - 1] = 0.0
        for windy in (False, True):
            rng = np.random.default_rng(1000 + 10 * seed + windy)
            cases.append(dict(
                name=("nominal" if failed < 0 else f"rotor{failed}") + ("_wind" if windy else ""),
                failed=failed, alive=alive, wind=SPEC_WIND.copy() if windy else np.zeros(3),
                x0=hover(P, alive), u=random_walk_commands(rng, steps, alive, P)))
    return cases
