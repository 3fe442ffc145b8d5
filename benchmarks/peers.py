"""What a Python user would write instead of wfjax, for the benchmark.

- ``numba_fitness``: a hand-written numba loop, ``parallel=True`` over candidates,
  ``fastmath=True``: the strongest compiled peer.
- ``numpy_fitness``: the same simulation vectorised over candidates with NumPy.
- ``tests/reference.py``'s ``rollout``: one candidate at a time in plain Python (how MATLAB code
  of this kind is written); the benchmark times a sample and scales.

All follow the semantics documented in ``wfjax.sim.rollout`` exactly.
"""

from __future__ import annotations

import math

import numpy as np

from wfjax.sim import wall_arrays


def peer_model(cfg):
    """``cfg`` with the model the scalar peers implement: the Euler model's forward-Euler step,
    ideal wheels and the plain objective (no turn effort)."""
    from wfjax.report.reproduce import euler_model

    return euler_model(cfg)


def flat_params(cfg, dtype=np.float64) -> dict:
    """Everything the peers need from a TuneConfig, as NumPy arrays and floats."""
    if cfg != peer_model(cfg):
        raise ValueError("the peers implement the Euler model only: use peer_model(cfg)")
    geo = cfg.geometry
    w = wall_arrays(geo)
    r, s, c, m = cfg.robot, cfg.sensor, cfg.controller, cfg.simulation
    worst_error = max(s.max_range - c.setpoint, c.setpoint)
    if m.objective not in ("mse", "rmse"):
        raise ValueError("the peers implement the mse objective only")
    return {
        "wall_start": w["start"].astype(dtype),
        "wall_vec": w["vec"].astype(dtype),
        "wall_inv_len2": (1.0 / w["length"] ** 2).astype(dtype),
        "followed": w["followed"].astype(dtype),
        "wall_arc": w["arc"].astype(dtype),
        "wall_len": w["length"].astype(dtype),
        "ray_cos": np.cos(s.angles).astype(dtype),
        "ray_sin": np.sin(s.angles).astype(dtype),
        "scalars": np.array(
            [
                w["loop"],  # 0 loop length
                *geo.start,  # 1-3
                s.max_range,  # 4
                r.speed,  # 5
                r.wheel_base,  # 6
                r.wheel_radius,  # 7
                r.max_wheel_speed,  # 8
                r.body_radius,  # 9
                c.setpoint,  # 10
                c.output_limit,  # 11
                c.integral_limit,  # 12
                m.dt / (c.derivative_filter + m.dt),  # 13 derivative blend
                m.dt,  # 14
                m.crash_weight * worst_error**2,  # 15 crash cost
                m.stall_weight * worst_error**2,  # 16 stall cost
                m.min_progress * r.speed * m.steps * m.dt,  # 17 target progress
                m.steps,  # 18
                1.0 if m.objective == "rmse" else 0.0,  # 19
            ],
            dtype=np.float64,
        ),
    }


def _numba_kernel():
    import numba

    jit = numba.njit(fastmath=True, cache=False, inline="always")

    @jit
    def sense(x, y, ch, sh, wall_start, wall_vec, ray_cos, ray_sin, max_range):
        best = max_range
        for a in range(ray_cos.shape[0]):
            dx = ch * ray_cos[a] - sh * ray_sin[a]
            dy = sh * ray_cos[a] + ch * ray_sin[a]
            for w in range(wall_start.shape[0]):
                sx, sy = wall_vec[w, 0], wall_vec[w, 1]
                wx, wy = wall_start[w, 0] - x, wall_start[w, 1] - y
                den = dx * sy - dy * sx
                if abs(den) < 1e-9:
                    continue
                t = (wx * sy - wy * sx) / den
                u = (wx * dy - wy * dx) / den
                if t >= 0.0 and u >= 0.0 and u <= 1.0 and t < best:
                    best = t
        return best

    @jit
    def nearest(x, y, wall_start, wall_vec, wall_inv_len2, followed, wall_arc, wall_len):
        best_d2, arc_pos, best_f = np.inf, 0.0, np.inf
        for w in range(wall_start.shape[0]):
            rx, ry = x - wall_start[w, 0], y - wall_start[w, 1]
            u = (rx * wall_vec[w, 0] + ry * wall_vec[w, 1]) * wall_inv_len2[w]
            u = min(max(u, 0.0), 1.0)
            ex, ey = rx - u * wall_vec[w, 0], ry - u * wall_vec[w, 1]
            d2 = ex * ex + ey * ey
            best_d2 = min(best_d2, d2)
            if followed[w] > 0 and d2 < best_f:
                best_f = d2
                arc_pos = wall_arc[w] + u * wall_len[w]
        return best_d2, arc_pos

    @numba.njit(parallel=True, fastmath=True, cache=False)
    def run(
        gains, wall_start, wall_vec, wall_inv_len2, followed, wall_arc, wall_len, ray_cos, ray_sin, scalars
    ):
        n = gains.shape[0]
        loop = scalars[0]
        max_range, speed, base, radius = scalars[4], scalars[5], scalars[6], scalars[7]
        max_wheel, body, setpoint, out_lim = scalars[8], scalars[9], scalars[10], scalars[11]
        int_lim, blend, dt, crash_cost = scalars[12], scalars[13], scalars[14], scalars[15]
        stall_cost, target, steps, use_sqrt = scalars[16], scalars[17], int(scalars[18]), scalars[19]
        out = np.empty(n)
        for k in numba.prange(n):
            kp, ki, kd = gains[k, 0], gains[k, 1], gains[k, 2]
            x, y, th = scalars[1], scalars[2], scalars[3]
            prev_error = (
                sense(x, y, math.cos(th), math.sin(th), wall_start, wall_vec, ray_cos, ray_sin, max_range)
                - setpoint
            )
            _, arc = nearest(x, y, wall_start, wall_vec, wall_inv_len2, followed, wall_arc, wall_len)
            integral = 0.0
            deriv = 0.0
            alive = True
            progress = 0.0
            cost = 0.0
            for _t in range(steps):
                d2, new_arc = nearest(x, y, wall_start, wall_vec, wall_inv_len2, followed, wall_arc, wall_len)
                alive = alive and math.sqrt(d2) > body
                if alive:
                    delta = new_arc - arc
                    if loop > 0:
                        delta -= loop * np.round(delta / loop)
                    progress += delta
                arc = new_arc
                if not alive:
                    cost += crash_cost
                    continue
                ch, sh = math.cos(th), math.sin(th)
                error = sense(x, y, ch, sh, wall_start, wall_vec, ray_cos, ray_sin, max_range) - setpoint
                integral = min(max(integral + error * dt, -int_lim), int_lim)
                deriv += blend * ((error - prev_error) / dt - deriv)
                prev_error = error
                u = min(max(kp * error + ki * integral + kd * deriv, -out_lim), out_lim)
                right = min(max((speed - u * base / 2) / radius, -max_wheel), max_wheel)
                left = min(max((speed + u * base / 2) / radius, -max_wheel), max_wheel)
                v = radius * (right + left) / 2
                omega = radius * (right - left) / base
                x += v * ch * dt
                y += v * sh * dt
                th += omega * dt
                cost += error * error
            shortfall = min(max(1.0 - progress / target, 0.0), 1.0) if target > 0 else 0.0
            f = cost / steps + stall_cost * shortfall
            out[k] = math.sqrt(f) if use_sqrt > 0 else f
        return out

    return run


_NUMBA = None


def numba_fitness(gains: np.ndarray, params: dict) -> np.ndarray:
    """(N, 3) gains -> (N,) fitness with the numba kernel (dtype follows ``params``)."""
    global _NUMBA
    if _NUMBA is None:
        _NUMBA = _numba_kernel()
    dtype = params["wall_start"].dtype
    return _NUMBA(
        np.asarray(gains, dtype),
        params["wall_start"],
        params["wall_vec"],
        params["wall_inv_len2"],
        params["followed"],
        params["wall_arc"],
        params["wall_len"],
        params["ray_cos"],
        params["ray_sin"],
        params["scalars"],
    )


def numpy_fitness(gains: np.ndarray, params: dict) -> np.ndarray:
    """(N, 3) gains -> (N,) fitness, every step vectorised over the N candidates (float64)."""
    g = np.asarray(gains, np.float64)
    n = g.shape[0]
    sc = params["scalars"]
    loop, max_range, speed, base, radius = sc[0], sc[4], sc[5], sc[6], sc[7]
    max_wheel, body, setpoint, out_lim, int_lim = sc[8], sc[9], sc[10], sc[11], sc[12]
    blend, dt, crash_cost, stall_cost, target, steps = sc[13], sc[14], sc[15], sc[16], sc[17], int(sc[18])
    a, s, inv = params["wall_start"], params["wall_vec"], params["wall_inv_len2"]
    followed, arc0, length = params["followed"] > 0, params["wall_arc"], params["wall_len"]
    rc, rs = params["ray_cos"], params["ray_sin"]

    def sense(x, y, ch, sh):
        dx = (ch[:, None] * rc - sh[:, None] * rs)[:, :, None]  # (N, R, 1)
        dy = (sh[:, None] * rc + ch[:, None] * rs)[:, :, None]
        wx = (a[:, 0] - x[:, None])[:, None, :]  # (N, 1, W)
        wy = (a[:, 1] - y[:, None])[:, None, :]
        den = dx * s[:, 1] - dy * s[:, 0]
        parallel = np.abs(den) < 1e-9
        safe = np.where(parallel, 1.0, den)
        t = (wx * s[:, 1] - wy * s[:, 0]) / safe
        u = (wx * dy - wy * dx) / safe
        hit = ~parallel & (t >= 0) & (u >= 0) & (u <= 1)
        return np.minimum(np.where(hit, t, np.inf).min(axis=(1, 2)), max_range)

    def nearest(x, y):
        rx, ry = x[:, None] - a[:, 0], y[:, None] - a[:, 1]
        u = np.clip((rx * s[:, 0] + ry * s[:, 1]) * inv, 0.0, 1.0)
        d2 = (rx - u * s[:, 0]) ** 2 + (ry - u * s[:, 1]) ** 2
        masked = np.where(followed, d2, np.inf)
        k = np.argmin(masked, axis=1)
        rows = np.arange(n)
        return d2.min(axis=1), arc0[k] + u[rows, k] * length[k]

    x = np.full(n, sc[1])
    y = np.full(n, sc[2])
    th = np.full(n, sc[3])
    prev = sense(x, y, np.cos(th), np.sin(th)) - setpoint
    _, arc = nearest(x, y)
    integral = np.zeros(n)
    deriv = np.zeros(n)
    alive = np.ones(n, bool)
    progress = np.zeros(n)
    cost = np.zeros(n)
    for _ in range(steps):
        d2, new_arc = nearest(x, y)
        alive &= np.sqrt(d2) > body
        delta = new_arc - arc
        if loop > 0:
            delta -= loop * np.round(delta / loop)
        progress += np.where(alive, delta, 0.0)
        arc = new_arc
        ch, sh = np.cos(th), np.sin(th)
        error = sense(x, y, ch, sh) - setpoint
        integral = np.clip(integral + error * dt, -int_lim, int_lim)
        deriv += blend * ((error - prev) / dt - deriv)
        prev = error
        u = np.clip(g[:, 0] * error + g[:, 1] * integral + g[:, 2] * deriv, -out_lim, out_lim)
        right = np.clip((speed - u * base / 2) / radius, -max_wheel, max_wheel)
        left = np.clip((speed + u * base / 2) / radius, -max_wheel, max_wheel)
        v = np.where(alive, radius * (right + left) / 2, 0.0)
        omega = np.where(alive, radius * (right - left) / base, 0.0)
        x, y, th = x + v * ch * dt, y + v * sh * dt, th + omega * dt
        cost += np.where(alive, error * error, crash_cost)
    shortfall = np.clip(1.0 - progress / target, 0.0, 1.0) if target > 0 else 0.0
    f = cost / steps + stall_cost * shortfall
    return np.sqrt(f) if sc[19] > 0 else f
