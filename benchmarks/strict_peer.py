"""A strict-IEEE compiled peer: numba, wfjax's model transcribed operation by operation, no fast math.

``simd_peer.py`` is written for speed with ``fastmath``; this one computes every quantity of
wfjax's rollout (``wfjax.sim.rollout``) with the same operations in the same order, each
constant in the run's precision (float32 or float64, as the TuneConfig says), and no fast math:
a timing against it compares the same work, and its results are the model's to within a
rounding. It takes from wfjax only the scenario's numbers (``wfjax.sim.sim_params``: walls, the
lag's coefficients and Gauss nodes, all host-side) and the cosines and sines of the ray mount
angles and of the start heading, computed by XLA once (constants of the scenario: the step
itself has no trigonometric call; the heading's cosine and sine are carried and rotated by the
short Taylor polynomial of ``robot.small_angle_cos_sin``).

It is not bit-identical to ``wfjax.evaluate`` (the issue "Close to the floor" asks for that):
on 251 gain sets (uniform in the box and wider) 2 agree to the bit in float64 and the median
relative difference is 1.3e-9; on the benchmark's 64 sets in [0.1, 0.9]^3 the median is 3e-12
in float64 and 1e-3 in float32 (a last-bit difference grows along a run, most in float32).
What XLA does that a transcription does not, found by replaying wfjax's recorded intermediate
values step by step and reading its optimised HLO (JAX 0.10.2, CPU): LLVM contracts a product
that feeds an add or a subtract into one fused multiply-add (``a * b + c`` is ``fma(a, b, c)``;
of ``a * b - c * d`` the left product is fused), the small-turn polynomial included; XLA's
algebraic simplifier rewrites some divisions by a scalar into a multiplication by its
reciprocal, computed once (a wheel command ``(v + h) / R`` as ``(v + h) * (1 / R)``), and
reassociates products with constants (``0.5 * (-u) * base`` as ``(-u) * (base * 0.5)``). An
exact peer has to make each of these choices where XLA makes them, program by program;
``fastmath={"contract"}`` alone (numba's LLVM contracting on its own terms) got 6 of 251.

It implements wfjax's default model (``integrator = "exact"``, motor lag, one plant sub-step per
control period, the ``mse`` objective, no sensor noise, no latency, the sensor at the axle
midpoint, matched wheels) for the unconstrained problem (``requirements`` none: the margins
penalty is a separate cost).

Layout: candidates on the innermost loop (one row per state variable, so LLVM vectorises the
loops over candidates), blocks of candidates spread over the cores with ``prange``.

Operations per candidate-step (what the benchmark's floor uses), counted from the loops below:
per wall 13 (the distance and the followed argmin), per ray-wall pair 17 (two cross products
and a third, one division, the hit test, the minimum), per ray 6 (its direction), then about
95 for the progress, PID, wheels, plant (three Gauss nodes and the step's turn, each a pair of
polynomials) and cost; a division counts as one.
"""

from __future__ import annotations

import numpy as np

BLOCK = 64  # most candidates per block
VECTOR = 16  # a block is a whole number of the widest vector (AVX-512, float32)

# indices into the scalars array
(
    X0, Y0, COS0, SIN0, MAX_RANGE, SPEED, BASE, RADIUS, MAX_WHEEL, BODY, SETPOINT, OUT_LIM, INT_LIM,
    FILTER, DT, CRASH, STALL, MIN_PROGRESS, STEPS, DECAY, MEAN, EFFORT, TOL, EPS, LOOP, ZERO, ONE, HALF,
    INF, C2, C4, C6, C8, C10, S3, S5, S7, S9, S11, THETA0,
) = range(40)  # fmt: skip
NUM_SCALARS = 40
# per-candidate-step operations (see the module docstring)
PER_WALL, PER_PAIR, PER_RAY, PER_STEP = 13, 17, 6, 95


def supported(cfg) -> str | None:
    """Why the strict peer cannot run ``cfg`` (None: it can)."""
    from wfjax.sim import plant_substeps

    r, s, c, m = cfg.robot, cfg.sensor, cfg.controller, cfg.simulation
    if m.integrator != "exact" or r.motor_tau <= 0 or plant_substeps(r, m) != 1 or m.objective != "mse":
        return "the strict peer implements the default model: exact, lagging wheels, one sub-step, mse"
    if s.noise_std > 0 or c.latency > 0 or any(s.origin) or r.wheel_radius_mismatch:
        return "the strict peer has no sensor noise, latency, sensor offset or wheel mismatch"
    if cfg.requirements.active or cfg.robust.samples:
        return "the strict peer scores the nominal, unconstrained problem"
    return None


def strict_params(cfg) -> dict:
    """Everything the kernel needs, from wfjax's own ``sim_params`` in the config's precision."""
    import jax
    import jax.numpy as jnp

    import wfjax

    why = supported(cfg)
    if why:
        raise ValueError(why)
    x64 = cfg.simulation.precision == "float64"
    dtype = np.float64 if x64 else np.float32
    with jax.enable_x64(x64):
        p, static = wfjax.sim.sim_params(cfg, dtype)
        if not static.small_turns:
            raise ValueError("the strict peer needs every turn of a step below robot.SMALL_TURN")
        # The scenario's only transcendentals, computed by XLA as the rollout does.
        cos_sin = jax.jit(lambda a: (jnp.cos(a), jnp.sin(a)))
        ray_cos, ray_sin = (np.asarray(v) for v in cos_sin(p.ray_angles))
        head_cos, head_sin = (np.asarray(v) for v in cos_sin(p.start[2]))
    v = {k: np.asarray(getattr(p, k)) for k in p._fields}
    sc = np.zeros(NUM_SCALARS, dtype)
    for index, value in [
        (X0, v["start"][0]), (Y0, v["start"][1]), (THETA0, v["start"][2]), (COS0, head_cos),
        (SIN0, head_sin), (MAX_RANGE, v["max_range"]), (SPEED, v["speed"]), (BASE, v["wheel_base"]),
        (RADIUS, v["wheel_radius"]),
        (MAX_WHEEL, v["max_wheel_speed"]), (BODY, v["body_radius"]), (SETPOINT, v["setpoint"]),
        (OUT_LIM, v["output_limit"]), (INT_LIM, v["integral_limit"]), (FILTER, v["derivative_filter"]),
        (DT, v["dt"]), (CRASH, v["crash_weight"]), (STALL, v["stall_weight"]),
        (MIN_PROGRESS, v["min_progress"]), (STEPS, static.steps), (DECAY, v["wheel_decay"]),
        (MEAN, v["wheel_mean"]), (EFFORT, v["effort_weight"] if static.effort else 0.0),
        (TOL, 64 * np.finfo(dtype).eps), (EPS, 1e-9), (LOOP, v["loop_length"]), (ZERO, 0.0), (ONE, 1.0),
        (HALF, 0.5), (INF, np.inf),
        # small_angle_cos_sin's coefficients, as XLA rounds the Python literals to the dtype
        (C2, -1 / 2), (C4, 1 / 24), (C6, -1 / 720), (C8, 1 / 40320), (C10, 3628800),
        (S3, -1 / 6), (S5, 1 / 120), (S7, -1 / 5040), (S9, 1 / 362880), (S11, 39916800),
    ]:  # fmt: skip
        sc[index] = value
    walls = np.stack(
        [v["wall_start"][:, 0], v["wall_start"][:, 1], v["wall_vec"][:, 0], v["wall_vec"][:, 1],
         v["wall_inv_len2"], v["followed"], v["wall_arc"], v["wall_len"]]
    ).astype(dtype)  # fmt: skip
    return {
        "walls": np.ascontiguousarray(walls),  # (8, W)
        "rays": np.ascontiguousarray(np.stack([ray_cos, ray_sin]).astype(dtype)),  # (2, R)
        "nodes": np.ascontiguousarray(v["lag_nodes"].T.astype(dtype)),  # (4, 3): s, weight, decay, lag
        "scalars": sc,
    }


def _kernel(block: int, compiled: bool = True):
    """The kernel for blocks of ``block`` candidates (a compile-time constant); with
    ``compiled=False`` the same code as plain Python (slow; what the tests run without numba)."""
    if compiled:
        import numba

        njit, prange = numba.njit, numba.prange
    else:

        def njit(*_, **__):
            return lambda fn: fn

        prange = range

    @njit(inline="always", fastmath=False, cache=True)
    def small_turn(a, sc):  # robot.small_angle_cos_sin, its operations in its order
        a2 = a * a
        cos = sc[ONE] + a2 * (sc[C2] + a2 * (sc[C4] + a2 * (sc[C6] + a2 * (sc[C8] - a2 / sc[C10]))))
        sin = a * (sc[ONE] + a2 * (sc[S3] + a2 * (sc[S5] + a2 * (sc[S7] + a2 * (sc[S9] - a2 / sc[S11])))))
        return cos, sin

    @njit(parallel=True, fastmath=False, cache=True, error_model="numpy")
    def run(gains, walls, rays, nodes, sc):  # noqa: C901 (one straight-line step, as wfjax's)
        n = gains.shape[1]
        blocks = (n + block - 1) // block
        out = np.empty(n, dtype=gains.dtype)
        num_walls, num_rays, steps = walls.shape[1], rays.shape[1], int(sc[STEPS])
        zero, one, half, inf = sc[ZERO], sc[ONE], sc[HALF], sc[INF]
        dt = sc[DT]
        # per-run constants, computed in the dtype as wfjax's program computes them
        worst = max(sc[MAX_RANGE] - sc[SETPOINT], sc[SETPOINT])
        c_worst = worst * worst
        crash_cost = sc[CRASH] * c_worst
        blend = dt / (sc[FILTER] + dt)
        target = sc[MIN_PROGRESS] * sc[SPEED] * sc[STEPS] * dt
        loop = sc[LOOP]
        safe_loop = loop if loop > zero else one
        for b in prange(blocks):
            lo = b * block
            m = min(block, n - lo)
            # x y theta wheel_r wheel_l integral previous_error derivative alive arc progress cost
            # cos sin previous_x previous_y valid
            st = np.zeros((17, block), dtype=gains.dtype)
            kp = np.zeros(block, dtype=gains.dtype)
            ki = np.zeros(block, dtype=gains.dtype)
            kd = np.zeros(block, dtype=gains.dtype)
            nearest = np.zeros(block, dtype=gains.dtype)
            best_d2 = np.zeros(block, dtype=gains.dtype)
            best_arc = np.zeros(block, dtype=gains.dtype)
            cos_h = np.zeros(block, dtype=gains.dtype)
            sin_h = np.zeros(block, dtype=gains.dtype)
            shortest = np.zeros(block, dtype=gains.dtype)
            for i in range(m):
                g0, g1, g2 = gains[0, lo + i], gains[1, lo + i], gains[2, lo + i]
                valid = np.isfinite(g0) and np.isfinite(g1) and np.isfinite(g2)
                kp[i], ki[i], kd[i] = (g0, g1, g2) if valid else (zero, zero, zero)
                st[16, i] = one if valid else zero
                st[0, i], st[1, i], st[2, i] = sc[X0], sc[Y0], sc[THETA0]
                st[3, i] = st[4, i] = sc[SPEED] / sc[RADIUS]
                st[8, i] = one
                st[12, i], st[13, i] = sc[COS0], sc[SIN0]
                st[14, i], st[15, i] = sc[X0], sc[Y0]
            for t in range(-1, steps):  # t = -1: the start's arc position and error
                for i in range(m):
                    nearest[i] = inf
                    best_d2[i] = inf
                    best_arc[i] = zero
                for w in range(num_walls):
                    ax, ay, sx, sy = walls[0, w], walls[1, w], walls[2, w], walls[3, w]
                    inv, followed, arc0, length = walls[4, w], walls[5, w], walls[6, w], walls[7, w]
                    for i in range(m):
                        rx = st[0, i] - ax
                        ry = st[1, i] - ay
                        along = min(max((rx * sx + ry * sy) * inv, zero), one)
                        ex = rx - along * sx
                        ey = ry - along * sy
                        d2 = ex * ex + ey * ey
                        nearest[i] = min(nearest[i], d2)
                        better = (followed > zero) and (d2 < best_d2[i])  # argmin: the first
                        best_d2[i] = d2 if better else best_d2[i]
                        best_arc[i] = arc0 + along * length if better else best_arc[i]
                for i in range(m):
                    cos_h[i] = st[12, i]
                    sin_h[i] = st[13, i]
                    shortest[i] = sc[MAX_RANGE]
                for a in range(num_rays):
                    rc, rs = rays[0, a], rays[1, a]
                    for w in range(num_walls):
                        ax, ay, sx, sy = walls[0, w], walls[1, w], walls[2, w], walls[3, w]
                        for i in range(m):
                            dx = cos_h[i] * rc - sin_h[i] * rs
                            dy = sin_h[i] * rc + cos_h[i] * rs
                            wx = ax - st[0, i]
                            wy = ay - st[1, i]
                            along_ray = wx * sy - wy * sx
                            denom = dx * sy - dy * sx
                            parallel = abs(denom) < sc[EPS]
                            inverse = one / (one if parallel else denom)
                            tt = along_ray * inverse
                            u = (wx * dy - wy * dx) * inverse
                            hit = (not parallel) and (tt >= zero) and (u >= -sc[TOL]) and (u <= one + sc[TOL])
                            shortest[i] = min(shortest[i], tt if hit else inf)
                if t < 0:
                    for i in range(m):
                        st[9, i] = best_arc[i]
                        st[6, i] = shortest[i] - sc[SETPOINT]
                    continue
                for i in range(m):
                    x, y = st[0, i], st[1, i]
                    alive = (st[8, i] > zero) and (np.sqrt(nearest[i]) > sc[BODY])
                    arc = best_arc[i]
                    cx = x - st[14, i]
                    cy = y - st[15, i]
                    chord = np.sqrt(cx * cx + cy * cy)
                    delta = arc - st[9, i]
                    wrapped = delta - safe_loop * np.round(delta / safe_loop)
                    delta = wrapped if loop > zero else delta
                    advance = min(max(delta, -chord), chord)
                    st[10, i] = st[10, i] + (advance if alive else zero)
                    st[9, i] = arc
                    st[14, i], st[15, i] = x, y
                    error = shortest[i] - sc[SETPOINT]
                    # PID (controller.pid_step)
                    integral = min(max(st[5, i] + error * dt, -sc[INT_LIM]), sc[INT_LIM])
                    raw = (error - st[6, i]) / dt
                    derivative = st[7, i] + blend * (raw - st[7, i])
                    u = kp[i] * error + ki[i] * integral + kd[i] * derivative
                    u = min(max(u, -sc[OUT_LIM]), sc[OUT_LIM])
                    st[5, i], st[6, i], st[7, i] = integral, error, derivative
                    # wheels (robot.wheel_speeds of the turn-rate command -u, clamped)
                    half_turn = half * -u * sc[BASE]
                    right = min(max((sc[SPEED] + half_turn) / sc[RADIUS], -sc[MAX_WHEEL]), sc[MAX_WHEEL])
                    left = min(max((sc[SPEED] - half_turn) / sc[RADIUS], -sc[MAX_WHEEL]), sc[MAX_WHEEL])
                    # the plant (rollout._plant, robot.lagged_step)
                    live = one if alive else zero
                    gap_r = st[3, i] - right
                    gap_l = st[4, i] - left
                    v_c = live * (half * sc[RADIUS] * (right + left))
                    w_c = live * (sc[RADIUS] * (right - left) / sc[BASE])
                    v_g = live * (half * sc[RADIUS] * (gap_r + gap_l))
                    w_g = live * (sc[RADIUS] * (gap_r - gap_l) / sc[BASE])
                    ch, sh = st[12, i], st[13, i]
                    move_x = zero
                    move_y = zero
                    for q in range(3):
                        turn = w_c * nodes[0, q] + w_g * nodes[3, q]
                        speed = nodes[1, q] * (v_c + v_g * nodes[2, q])
                        ct, stt = small_turn(turn, sc)
                        move_x = move_x + speed * (ch * ct - sh * stt)
                        move_y = move_y + speed * (sh * ct + ch * stt)
                    omega = w_c + w_g * sc[MEAN]
                    st[0, i] = x + dt * move_x
                    st[1, i] = y + dt * move_y
                    st[2, i] = st[2, i] + omega * dt
                    ct, stt = small_turn(omega * dt, sc)
                    st[12, i] = ch * ct - sh * stt
                    st[13, i] = sh * ct + ch * stt
                    new_r = right + gap_r * sc[DECAY]
                    new_l = left + gap_l * sc[DECAY]
                    st[3, i] = new_r if alive else st[3, i]
                    st[4, i] = new_l if alive else st[4, i]
                    step_cost = error * error + sc[EFFORT] * u * u
                    st[11, i] = st[11, i] + (step_cost if alive else crash_cost)
                    st[8, i] = one if alive else zero
            for i in range(m):
                steps_f = sc[STEPS]
                shortfall = min(max(one - st[10, i] / (target if target > zero else one), zero), one)
                shortfall = shortfall if target > zero else zero
                fitness = st[11, i] / steps_f + sc[STALL] * c_worst * shortfall
                worst_fitness = crash_cost + sc[STALL] * c_worst
                ok = st[16, i] > zero and np.isfinite(fitness)
                out[lo + i] = fitness if ok else worst_fitness
        return out

    return run


_KERNELS: dict = {}


def block_size(n: int, threads: int) -> int:
    """Candidates per block of a batch of ``n`` on ``threads`` cores: every core a block for a
    small batch, blocks of ``BLOCK`` for a large one; whole vectors."""
    per_thread = -(-n // max(threads, 1))
    return min(BLOCK, -(-per_thread // VECTOR) * VECTOR)


def strict_fitness(gains: np.ndarray, params: dict, compiled: bool = True) -> np.ndarray:
    """(N, 3) gains -> (N,) fitness of wfjax's model (dtype follows ``params``); ``compiled``:
    numba's kernel, else the same code run by Python."""
    dtype = params["scalars"].dtype
    if compiled:
        import numba

        block = block_size(len(gains), numba.get_num_threads())
    else:
        block = -(-len(gains) // VECTOR) * VECTOR
    if (block, compiled) not in _KERNELS:
        _KERNELS[block, compiled] = _kernel(block, compiled)
    return _KERNELS[block, compiled](
        np.ascontiguousarray(np.asarray(gains, dtype).T), params["walls"], params["rays"], params["nodes"],
        params["scalars"],
    )  # fmt: skip


def operations(params: dict) -> int:
    """Operations per candidate-step of the kernel (the module docstring's count)."""
    walls, rays = params["walls"].shape[1], params["rays"].shape[1]
    return PER_WALL * walls + PER_PAIR * walls * rays + PER_RAY * rays + PER_STEP
