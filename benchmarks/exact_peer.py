"""An exact compiled peer: numba, the bits of ``wfjax.evaluate`` in float32 and float64.

``simd_peer.py`` is written for speed with ``fastmath``; this one computes every number of
wfjax's rollout (``wfjax.sim.rollout``) as XLA's CPU program computes it, so that a timing
against it compares the same arithmetic. It takes from wfjax only the scenario's numbers
(``wfjax.sim.sim_params``: walls, the lag's coefficients and Gauss nodes, all host-side) and
the cosines and sines of the ray mount angles and of the start heading, computed by XLA once
(constants of the scenario: the step has no trigonometric call; the heading's cosine and sine
are carried and rotated by the short Taylor polynomial of ``robot.small_angle_cos_sin``).

What "as XLA computes it" took (JAX 0.10.2, CPU), found by replaying wfjax's recorded
trajectory step by step against candidate formulas and reading the optimised HLO
(``XLA_FLAGS=--xla_dump_to=DIR``):

- every product that feeds an add or a subtract in one kernel is one fused multiply-add
  (LLVM contracts them), the left product where both operands are products: ``a * b + c * d``
  is ``fma(a, b, c * d)``, ``c - a * b`` is ``fma(-a, b, c)``; the polynomials too;
- XLA's simplifier drops the ``0.0 +`` that starts the Gauss nodes' sum, so nodes 0 and 1 are
  added as ``fma(s0, h0, s1 * h1)``; it rewrites ``0.5 * (-u) * base`` as
  ``(-u) * (base * 0.5)``; it divides by the constant step count and by the progress target as
  multiplications by their reciprocals (``cost * (1 / steps)``, ``progress * (1 / target)``),
  but keeps the divisions by the wheel radius, the wheel base and ``dt``;
- no other reassociation; divisions, square roots and the comparisons are IEEE.

``fma`` is LLVM's ``llvm.fma`` intrinsic (one instruction on a CPU with FMA). The benchmark and
``tests/test_exact_peer.py`` check the bits. A JAX release that changes XLA's simplifier or
fusion can change them: the pinned tests would show it first, and this list says where to look.

It implements wfjax's default model (``integrator = "exact"``, motor lag, one plant sub-step per
control period, the ``mse`` objective, no sensor noise, no latency, the sensor at the axle
midpoint, matched wheels) for the unconstrained problem (``requirements`` none: the margins
penalty is a separate cost), on any course.

Layout: candidates on the innermost loop (one row per state variable, so LLVM vectorises the
loops over candidates), blocks of candidates spread over the cores with ``prange``.

Operations per candidate-step (what the benchmark's floor uses), the instructions of the loops
below as written, each FMA, compare, select and division one: per wall 17 (the distance and
the followed argmin), per ray-wall pair 23 (three cross products, one division, the hit test,
the minimum), per ray 4 (its direction), and about 80 for the progress, PID, wheels, plant
(three Gauss nodes and the step's turn, each a pair of polynomials) and cost: 1,176 on the
default course (6 walls, 7 rays). A kernel that folds the walls in as constants, drops the
products with 0 and shares the divisions does fewer (the issue "Close to the floor": 644).
"""

from __future__ import annotations

from fractions import Fraction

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
PER_WALL, PER_PAIR, PER_RAY, PER_STEP = 17, 23, 4, 80


def supported(cfg) -> str | None:
    """Why the exact peer cannot run ``cfg`` (None: it can)."""
    from wfjax.sim import plant_substeps

    r, s, c, m = cfg.robot, cfg.sensor, cfg.controller, cfg.simulation
    if m.integrator != "exact" or r.motor_tau <= 0 or plant_substeps(r, m) != 1 or m.objective != "mse":
        return "the exact peer implements the default model: exact, lagging wheels, one sub-step, mse"
    if s.noise_std > 0 or c.latency > 0 or any(s.origin) or r.wheel_radius_mismatch:
        return "the exact peer has no sensor noise, latency, sensor offset or wheel mismatch"
    if cfg.requirements.active or cfg.robust.samples:
        return "the exact peer scores the nominal, unconstrained problem"
    return None


def exact_params(cfg) -> dict:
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
            raise ValueError("the exact peer needs every turn of a step below robot.SMALL_TURN")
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


def _fma_intrinsic():
    """``fma(a, b, c)``, ``a * b + c`` rounded once, for numba: LLVM's ``llvm.fma`` (one
    instruction where the CPU has FMA), as XLA's CPU code computes every product that feeds an
    add."""
    from numba import types
    from numba.extending import intrinsic

    @intrinsic
    def fma(typingctx, a, b, c):
        if not all(isinstance(x, types.Float) for x in (a, b, c)):
            return None

        def codegen(context, builder, signature, args):  # b and c cast to a's type (the run's)
            from llvmlite import ir

            args = [context.cast(builder, v, t, a) for v, t in zip(args, signature.args, strict=True)]
            kind = args[0].type
            declared = builder.module.declare_intrinsic("llvm.fma", [kind], ir.FunctionType(kind, [kind] * 3))
            return builder.call(declared, args)

        return a(a, b, c), codegen

    return fma


def _fma_python(a, b, c):
    """``a * b + c`` rounded once, in the type of ``a`` (exact rational arithmetic; float32
    rounded to nearest even from the exact value)."""
    exact = Fraction(float(a)) * Fraction(float(b)) + Fraction(float(c))
    if not isinstance(a, np.float32):
        return type(a)(float(exact)) if isinstance(a, np.floating) else float(exact)
    near = np.float32(float(exact))  # within one float32 step of the nearest
    candidates = [np.nextafter(near, np.float32(-np.inf)), near, np.nextafter(near, np.float32(np.inf))]
    return min(candidates, key=lambda v: (abs(Fraction(float(v)) - exact), int(v.view(np.int32)) & 1))


def _kernel(block: int, compiled: bool = True):
    """The kernel for blocks of ``block`` candidates (a compile-time constant); with
    ``compiled=False`` the same code as plain Python (slow; what the tests run without numba)."""
    if compiled:
        import numba

        njit, prange, fma = numba.njit, numba.prange, _fma_intrinsic()
    else:

        def njit(*_, **__):
            return lambda fn: fn

        prange, fma = range, _fma_python

    @njit(inline="always", fastmath=False, cache=True)
    def small_turn(a, sc):  # robot.small_angle_cos_sin, each "c + a2 * p" one FMA as XLA has it
        a2 = a * a
        cos = fma(a2, fma(a2, fma(a2, fma(a2, sc[C8] - a2 / sc[C10], sc[C6]), sc[C4]), sc[C2]), sc[ONE])
        sin = a * fma(a2, fma(a2, fma(a2, fma(a2, sc[S9] - a2 / sc[S11], sc[S7]), sc[S5]), sc[S3]), sc[ONE])
        return cos, sin

    @njit(inline="always", fastmath=False, cache=True)
    def node(q, w_c, w_g, v_c, v_g, ch, sh, nodes, sc):  # one Gauss node of robot.lagged_step
        turn = fma(w_c, nodes[0, q], w_g * nodes[3, q])
        speed = nodes[1, q] * fma(v_g, nodes[2, q], v_c)
        ct, stt = small_turn(turn, sc)
        return speed, fma(ch, ct, -(sh * stt)), fma(sh, ct, ch * stt)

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
                        along = min(max(fma(rx, sx, ry * sy) * inv, zero), one)
                        ex = fma(-along, sx, rx)
                        ey = fma(-along, sy, ry)
                        d2 = fma(ex, ex, ey * ey)
                        nearest[i] = min(nearest[i], d2)
                        better = (followed > zero) and (d2 < best_d2[i])  # argmin: the first
                        best_d2[i] = d2 if better else best_d2[i]
                        best_arc[i] = fma(along, length, arc0) if better else best_arc[i]
                for i in range(m):
                    cos_h[i] = st[12, i]
                    sin_h[i] = st[13, i]
                    shortest[i] = sc[MAX_RANGE]
                for a in range(num_rays):
                    rc, rs = rays[0, a], rays[1, a]
                    for w in range(num_walls):
                        ax, ay, sx, sy = walls[0, w], walls[1, w], walls[2, w], walls[3, w]
                        for i in range(m):
                            dx = fma(cos_h[i], rc, -(sin_h[i] * rs))
                            dy = fma(sin_h[i], rc, cos_h[i] * rs)
                            wx = ax - st[0, i]
                            wy = ay - st[1, i]
                            along_ray = fma(wx, sy, -(wy * sx))
                            denom = fma(dx, sy, -(dy * sx))
                            parallel = abs(denom) < sc[EPS]
                            inverse = one / (one if parallel else denom)
                            tt = along_ray * inverse
                            u = fma(wx, dy, -(wy * dx)) * inverse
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
                    chord = np.sqrt(fma(cx, cx, cy * cy))
                    delta = arc - st[9, i]
                    wrapped = fma(-safe_loop, np.round(delta / safe_loop), delta)
                    delta = wrapped if loop > zero else delta
                    advance = min(max(delta, -chord), chord)
                    st[10, i] = st[10, i] + (advance if alive else zero)
                    st[9, i] = arc
                    st[14, i], st[15, i] = x, y
                    error = shortest[i] - sc[SETPOINT]
                    # PID (controller.pid_step)
                    integral = min(max(fma(error, dt, st[5, i]), -sc[INT_LIM]), sc[INT_LIM])
                    raw = (error - st[6, i]) / dt
                    derivative = fma(blend, raw - st[7, i], st[7, i])
                    u = fma(kd[i], derivative, fma(kp[i], error, ki[i] * integral))
                    u = min(max(u, -sc[OUT_LIM]), sc[OUT_LIM])
                    st[5, i], st[6, i], st[7, i] = integral, error, derivative
                    # wheels (robot.wheel_speeds of the turn-rate command -u, clamped)
                    half_base = sc[BASE] * half  # XLA: 0.5 * (-u) * base as (-u) * (base * 0.5)
                    lim = sc[MAX_WHEEL]
                    right = min(max(fma(-u, half_base, sc[SPEED]) / sc[RADIUS], -lim), lim)
                    left = min(max(fma(u, half_base, sc[SPEED]) / sc[RADIUS], -lim), lim)
                    # the plant (rollout._plant, robot.lagged_step)
                    live = one if alive else zero
                    gap_r = st[3, i] - right
                    gap_l = st[4, i] - left
                    v_c = live * (half * sc[RADIUS] * (right + left))
                    w_c = live * (sc[RADIUS] * (right - left) / sc[BASE])
                    v_g = live * (half * sc[RADIUS] * (gap_r + gap_l))
                    w_g = live * (sc[RADIUS] * (gap_r - gap_l) / sc[BASE])
                    ch, sh = st[12, i], st[13, i]
                    # the three Gauss nodes: node 0's and node 1's terms added as one FMA, then node 2's
                    sp0, cx0, sy0 = node(0, w_c, w_g, v_c, v_g, ch, sh, nodes, sc)
                    sp1, cx1, sy1 = node(1, w_c, w_g, v_c, v_g, ch, sh, nodes, sc)
                    sp2, cx2, sy2 = node(2, w_c, w_g, v_c, v_g, ch, sh, nodes, sc)
                    move_x = fma(sp2, cx2, fma(sp0, cx0, sp1 * cx1))
                    move_y = fma(sp2, sy2, fma(sp0, sy0, sp1 * sy1))
                    omega = fma(w_g, sc[MEAN], w_c)
                    st[0, i] = fma(dt, move_x, x)
                    st[1, i] = fma(dt, move_y, y)
                    st[2, i] = fma(omega, dt, st[2, i])
                    ct, stt = small_turn(omega * dt, sc)
                    st[12, i] = fma(ch, ct, -(sh * stt))
                    st[13, i] = fma(sh, ct, ch * stt)
                    new_r = fma(gap_r, sc[DECAY], right)
                    new_l = fma(gap_l, sc[DECAY], left)
                    st[3, i] = new_r if alive else st[3, i]
                    st[4, i] = new_l if alive else st[4, i]
                    step_cost = fma(error, error, sc[EFFORT] * u * u)
                    st[11, i] = st[11, i] + (step_cost if alive else crash_cost)
                    st[8, i] = one if alive else zero
            for i in range(m):
                steps_f = sc[STEPS]
                # XLA: 1 - progress * (1 / target) and cost * (1 / steps), each reciprocal once,
                # and the left product of the sum fused
                recip_target = one / (target if target > zero else one)
                shortfall = min(max(fma(-st[10, i], recip_target, one), zero), one)
                shortfall = shortfall if target > zero else zero
                fitness = fma(st[11, i], one / steps_f, sc[STALL] * c_worst * shortfall)
                worst_fitness = fma(sc[CRASH], c_worst, sc[STALL] * c_worst)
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


def exact_fitness(gains: np.ndarray, params: dict, compiled: bool = True) -> np.ndarray:
    """(N, 3) gains -> (N,) fitness, the bits of ``wfjax.evaluate`` (dtype follows ``params``);
    ``compiled``: numba's kernel, else the same code run by Python (slow)."""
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
