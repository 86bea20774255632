"""Optimization-based context reasoning: the trajectory as nonlinear least squares over the cost map (Sec. V-C).

The predicted trajectory is N points x_i = x(t_0 + i h), i = 1..N (rear-axle centres, world frame),
with x_0 the current position and x_{-1} = x_0 - h v_0 (yaw_0) fixed, so the first point is anchored
to the current state and the initial velocity is the current speed. Finite differences give

    xdot_i  = (x_i - x_{i-1}) / h,        xddot_i = (x_{i+1} - 2 x_i + x_{i-1}) / h^2,
    kappa_i = (xdot_c,i x xddot_i) / (|xdot_c,i|^2 + eps)^(3/2),   xdot_c,i = (x_{i+1} - x_{i-1}) / (2h),

and the cost is the paper's Eq. (7),

    J = sum_i ( w_g f_g(x_i) + w_s f_s(x_i) + w_d sum_j f_d^j(x_i) + w_r f_r(x_i)
                + w_v f_v(x_i) + w_k f_k(x_i) + w_a f_a(x_i) ) h,

    f_g = alpha_g,solid (tau_b - d_solid)^2 1[d_solid <= tau_b] + alpha_g,broken (tau_b - d_broken)^2 1[...]
    f_s = alpha_s (tau_s - d_s)^2 1[d_s <= tau_s]                   (d < 0 beyond a line / inside an obstacle)
    f_d^j = alpha_d (d_o(x_i, j) - tau_o)^2 1[d_o < tau_o]          (x_pred,i^j from the previous round)
    f_r = alpha_r (d_r - tau_r)^2 ||xdot_i . r_hat||^2 for 0 < d_r <= tau_r (continued past the line), at the
          steps before the line's release (its light turning GREEN, when the signal timing is known)
    f_v = ||xdot_i - v_des,i||^2,   |v_des| = min(v_max, v_trend) along the lane
    f_k = alpha_k (|kappa_i| - kappa_max)^2 1[|kappa_i| > kappa_max]
    f_a = alpha_a (||xddot_i|| - a_max)^2 1[||xddot_i|| > a_max]

Refinements of the paper's terms (all in predictor.costmap): d_o is measured in agent j's heading
frame with its lateral part scaled by `moving_aspect` (an ellipse, so a car in the next lane does
not count), and for an agent ahead in the ego's lane it is the signed gap behind it (negative past
it: the ego is held behind, not pushed through); f_r decays linearly to 0 over `tau_pass` past the
line, so it is continuous; f_k and f_a use a C1-rounded hinge (+-eps) that the Gauss-Newton model
can see coming.

Each term is f = alpha r^2, so J = sum r'^2 with r' = sqrt(w alpha h) r: a nonlinear least-squares
problem. It is solved by Levenberg-Marquardt (at most 20 iterations, warm-started at the
interpreter's guess, a step is taken only when it lowers J, so the result is never worse than the
guess). It runs in two phases: the map terms alone for up to half the iterations, then every term
from the better start (the stiff finite-difference nonholonomic hinges otherwise stall the steps).
The residuals, J^T J (banded, 5 off-diagonals) and J^T r come from one casadi MX Function built once
per problem size (module cache, keyed by N, h and the padded obstacle / stop-line counts) and called
through casadi's low-overhead buffer interface; the damped normal equations are solved with LAPACK
pbsv. The cost-map fields enter as parameters: for each point the four corner values of its grid
cell, i.e. exactly a bilinear (casadi 'linear') interpolant, re-gathered whenever a point moves.

Measured choice (thread CPU time, bench cases of predictor.bench on the shared 2-core machine):
IPOPT (nlpsol, exact Hessian, max_iter 20) over the same residual graph built once: median 21 ms;
this Levenberg-Marquardt: 4.4 ms; the same graph as scalar SX instead of MX: about 3x slower.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from types import MappingProxyType

import casadi as ca
import numpy as np
from scipy.linalg.lapack import get_lapack_funcs

from predictor.costmap import FIELDS, CostMap, CostParams, r_barrier, r_red

TERMS = ("g", "s", "d", "r", "v", "k", "a")
DEFAULT_WEIGHTS = MappingProxyType({"g": 1.0, "s": 1.0, "d": 1.0, "r": 1.0, "v": 1.0, "k": 1.0, "a": 1.0})
_CURV_EPS = 1.0  # [(m/s)^2] regularises the curvature of a (nearly) standing vehicle
_LAM0, _LAM_UP, _LAM_DOWN = 1e-3, 8.0, 4.0  # Levenberg-Marquardt damping: start, after a rejected / accepted step
_EPS_KAPPA, _EPS_ACCEL = 0.02, 0.5  # [1/m], [m/s^2] half-widths of the rounded nonholonomic hinges
_BAND = 5  # every residual couples at most three consecutive points: J^T J has 5 off-diagonals


@dataclass(frozen=True)
class OptimizerParams:
    """Weights w of Eq. (7), the cost parameters (alphas, taus, kappa_max, a_max) and the solver limits."""

    weights: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_WEIGHTS))
    cost: CostParams = field(default_factory=CostParams)
    max_iter: int = 20
    max_agents: int = 6  # M, other agents in the moving-obstacle term (padded and masked)
    max_stop_lines: int = 2  # S, repelling stop lines (padded and masked)
    tol: float = 1e-2  # relative cost decrease below which the iteration stops
    atol: float = 1e-3  # a cost below this counts as zero (about 0.1 m/s off the desired speed at one step)

    def __post_init__(self) -> None:
        w = dict(self.weights)
        if set(w) != set(TERMS):
            raise ValueError(f"OptimizerParams.weights has keys {sorted(w)}; expected exactly {list(TERMS)}")
        for k, v in w.items():
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"OptimizerParams.weights[{k!r}] = {v!r}; expected a finite weight >= 0")
        object.__setattr__(self, "weights", MappingProxyType(w))
        if int(self.max_iter) != self.max_iter or self.max_iter < 0:
            raise ValueError(f"OptimizerParams.max_iter = {self.max_iter!r}; expected an integer >= 0")
        for name in ("max_agents", "max_stop_lines"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 0:
                raise ValueError(f"OptimizerParams.{name} = {getattr(self, name)!r}; expected an integer >= 0")
        for name in ("tol", "atol"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"OptimizerParams.{name} = {getattr(self, name)!r}; expected >= 0")

    def __getstate__(self) -> dict:
        """Pickles (a predictor sent to worker processes) carry the weights as a plain dict."""
        return {**self.__dict__, "weights": dict(self.weights)}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state, weights=MappingProxyType(dict(state["weights"])))


@dataclass(frozen=True)
class OptResult:
    """Optimized trajectory (N, 2) [m], weighted cost per term (sum = J), iterations, status and success."""

    trajectory: np.ndarray
    cost_per_term: dict[str, float]
    iterations: int
    status: str
    success: bool
    initial_cost: float = math.nan

    @property
    def cost(self) -> float:
        """Total cost J."""
        return float(sum(self.cost_per_term.values()))


# ----------------------------------------------------------------------------- the casadi problem
_PATCH = 2 + 4 * len(FIELDS)  # per point: cell (col, row) and 4 corners of each field
_SCALARS = ("tau_b", "tau_s", "tau_o", "moving_aspect", "follow_half_width", "follow_gap", "follow_headway_s",
            "car_length", "tau_r", "tau_pass", "stop_half_width", "kappa_max", "a_max")
_SCALES = ("solid", "broken", "s", "d", "r", "v", "k", "a")


def _soft_relu(z, eps: float):
    """max(z, 0) with its kink rounded over [-eps, eps] (C1, exactly 0 below -eps, z above eps).

    Used for the nonholonomic terms, whose finite-difference residuals (1/h^2) are stiff: the
    Gauss-Newton model then sees a limit coming; it exceeds max(z, 0) by at most eps / 4 (at z = 0).
    """
    return ca.if_else(z <= -eps, 0.0, ca.if_else(z >= eps, z, (z + eps) ** 2 / (4 * eps)))


def _layout(n: int, m: int, s: int) -> dict[str, tuple[int, int]]:
    sizes = {
        "anchor": 4, "grid": 6, "patch": _PATCH * n, "obs": 2 * n * m, "odir": 2 * n * m, "omask": n * m,
        "follow": m, "stop": 4 * s, "smask": n * s, "vdes": 2 * n, "scale": len(_SCALES), "scalar": len(_SCALARS),
    }
    out, off = {}, 0
    for k, v in sizes.items():
        out[k] = (off, off + v)
        off += v
    out["_size"] = (0, off)
    return out


class _Problem:
    """The MX residual function (cost per term, J^T J, J^T r) of one problem size and its evaluation buffers."""

    def __init__(self, n: int, h: float, m: int, s: int):
        self.n, self.m, self.s = n, m, s
        self.layout = _layout(n, m, s)
        X = ca.MX.sym("X", 2 * n)
        P = ca.MX.sym("P", self.layout["_size"][1])

        def par(name):
            a, b = self.layout[name]
            return P[a:b]

        x = ca.reshape(X, 2, n)
        anchor, grid = par("anchor"), par("grid")
        sc = dict(zip(_SCALES, ca.vertsplit(par("scale"))))
        q = dict(zip(_SCALARS, ca.vertsplit(par("scalar"))))
        pts = ca.horzcat(anchor[0:2], anchor[2:4], x)  # x_{-1}, x_0, x_1..x_N
        vel = (pts[:, 2:] - pts[:, 1:-1]) / h  # into x_1..x_N
        acc = (pts[:, 2:] - 2 * pts[:, 1:-1] + pts[:, :-2]) / h**2  # at x_0..x_{N-1}
        vc = (pts[:, 2:] - pts[:, :-2]) / (2 * h)
        kappa = (vc[0, :] * acc[1, :] - vc[1, :] * acc[0, :]) / (ca.sum1(vc**2) + _CURV_EPS) ** 1.5
        anorm = ca.sqrt(ca.sum1(acc**2) + 1e-6)
        # grid fields: bilinear within the cell given per point
        patch = ca.reshape(par("patch"), _PATCH, n)
        rel = x - ca.repmat(grid[0:2], 1, n)
        u = (rel[0, :] * grid[2] + rel[1, :] * grid[3]) * grid[4] - patch[0, :]
        v = (-rel[0, :] * grid[3] + rel[1, :] * grid[2]) * grid[5] - patch[1, :]
        d = []
        for f in range(len(FIELDS)):
            c = patch[2 + 4 * f : 6 + 4 * f, :]  # v00, v10 (col+1), v01 (row+1), v11
            d.append((1 - u) * (1 - v) * c[0, :] + u * (1 - v) * c[1, :] + (1 - u) * v * c[2, :] + u * v * c[3, :])
        res = {
            "g": ca.vertcat(sc["solid"] * r_barrier(d[0], q["tau_b"]).T, sc["broken"] * r_barrier(d[1], q["tau_b"]).T),
            "s": sc["s"] * r_barrier(d[2], q["tau_s"]).T,
        }
        # moving obstacles
        obs = ca.reshape(par("obs"), 2, n * m)
        odir = ca.reshape(par("odir"), 2, n * m)
        omask, follow = par("omask"), par("follow")
        xr = ca.repmat(x, 1, m)
        dx = xr - obs
        lon = dx[0, :] * odir[0, :] + dx[1, :] * odir[1, :]
        lat = -dx[0, :] * odir[1, :] + dx[1, :] * odir[0, :]
        d_ell = ca.sqrt(lon**2 + (q["moving_aspect"] * lat) ** 2 + 1e-6)
        fol = ca.repmat(follow.T, n, 1)  # (n, m) -> column-major flattened matches obs order (step fastest)
        fol = ca.reshape(fol, 1, n * m)
        # a followed vehicle: bumper gap minus the least time headway at the ego's speed, kept >= follow_gap
        speed = ca.repmat(ca.sqrt(ca.sum1(vel**2) + 1e-6), 1, m)
        gap = -lon - q["car_length"] - q["follow_headway_s"] * speed
        r_fol = ca.if_else(ca.fabs(lat) < q["follow_half_width"], r_barrier(gap, q["follow_gap"]),
                           r_barrier(d_ell, q["tau_o"]))
        res["d"] = sc["d"] * omask * (fol * r_fol + (1 - fol) * r_barrier(d_ell, q["tau_o"])).T
        # red lights
        stop = ca.reshape(par("stop"), 4, s) if s else None
        smask = ca.reshape(par("smask"), n, s) if s else None  # 1 at the steps at which line k repels
        rr = []
        for k in range(s):
            sp, sd = stop[0:2, k], stop[2:4, k]
            dxs = x - ca.repmat(sp, 1, n)
            d_r = -(dxs[0, :] * sd[0] + dxs[1, :] * sd[1])
            lat_r = sd[0] * dxs[1, :] - sd[1] * dxs[0, :]
            v_along = -(vel[0, :] * sd[0] + vel[1, :] * sd[1])
            gate = ca.if_else(ca.fabs(lat_r) < q["stop_half_width"], 1.0, 0.0) * smask[:, k].T  # per step
            rr.append(sc["r"] * (gate * r_red(d_r, v_along, q["tau_r"], q["tau_pass"])).T)
        res["r"] = ca.vertcat(*rr) if rr else ca.MX(0, 1)
        res["v"] = sc["v"] * ca.vec(vel - ca.reshape(par("vdes"), 2, n))
        res["k"] = sc["k"] * _soft_relu(ca.sqrt(kappa**2 + 1e-8) - q["kappa_max"], _EPS_KAPPA).T
        res["a"] = sc["a"] * _soft_relu(anorm - q["a_max"], _EPS_ACCEL).T
        r = ca.vertcat(*[res[t] for t in TERMS])
        terms = ca.vertcat(*[ca.sumsqr(res[t]) for t in TERMS])
        jac = ca.jacobian(r, X)
        jtj = ca.mtimes(jac.T, jac)
        fn_full = ca.Function("ls_full", [X, P], [terms, jtj, ca.densify(ca.mtimes(jac.T, r))])
        fn_cost = ca.Function("ls_cost", [X, P], [terms])
        self.x = np.zeros(2 * n)
        self.p = np.zeros(self.layout["_size"][1])
        self.terms = np.zeros(len(TERMS))
        sp = jtj.sparsity()
        rows, cols = np.array(sp.row()), np.repeat(np.arange(sp.size2()), np.diff(sp.colind()))
        if np.any(np.abs(rows - cols) > _BAND):
            raise RuntimeError(f"J^T J has entries beyond band {_BAND}; the residual coupling changed")
        upper = rows <= cols
        self._upper = np.nonzero(upper)[0]
        self._band_index = (_BAND + rows[upper] - cols[upper]) * (2 * n) + cols[upper]  # into (BAND+1, 2N)
        self.hess = np.zeros(sp.nnz())
        self.grad = np.zeros(2 * n)
        self._full_buf, self._full = fn_full.buffer()
        self._cost_buf, self._cost = fn_cost.buffer()
        for buf in (self._full_buf, self._cost_buf):
            buf.set_arg(0, memoryview(self.x))
            buf.set_arg(1, memoryview(self.p))
        self._full_buf.set_res(0, memoryview(self.terms))
        self._full_buf.set_res(1, memoryview(self.hess))
        self._full_buf.set_res(2, memoryview(self.grad))
        self._cost_buf.set_res(0, memoryview(self.terms))

    def put(self, p: np.ndarray, name: str, values) -> None:
        """Write parameter block `name` of a problem's own parameter vector `p` (loaded by `_solve`'s `load`)."""
        a, b = self.layout[name]
        p[a:b] = np.ravel(values, order="F") if np.ndim(values) > 1 else values

    def full(self) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        """Cost, cost per term, J^T J in upper banded storage (BAND+1, 2N), J^T r."""
        self._full()
        ab = np.zeros((_BAND + 1, 2 * self.n))
        ab.flat[self._band_index] = self.hess[self._upper]
        return float(self.terms.sum()), self.terms.copy(), ab, self.grad.copy()

    def cost(self) -> tuple[float, np.ndarray]:
        self._cost()
        return float(self.terms.sum()), self.terms.copy()


_CACHE: dict[tuple, _Problem] = {}


def _bucket(count: int, cap: int) -> int:
    """Padded size for `count` items: 0, 1, 2, 4, 8, ... capped at `cap` (few problem sizes, little padding)."""
    return 0 if count <= 0 else min(cap, 1 << (count - 1).bit_length())


def _problem(n: int, h: float, m: int, s: int) -> _Problem:
    """The cached problem of size (N, h, M, S); built on first use."""
    key = (n, round(h, 9), m, s)
    if key not in _CACHE:
        _CACHE[key] = _Problem(n, h, m, s)
    return _CACHE[key]


def _corners(costmap: CostMap) -> np.ndarray:
    """(rows-1, cols-1, 4 * fields): the four corner values v00, v10, v01, v11 of every field per cell."""
    out = []
    for name in FIELDS:
        f = np.asarray(costmap.fields[name], dtype=float)
        out += [f[:-1, :-1], f[:-1, 1:], f[1:, :-1], f[1:, 1:]]
    return np.stack(out, axis=-1)


def _patches(costmap: CostMap, corners: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """(N, PATCH): cell (col, row) of each point, then the corner values of every field in that cell."""
    g = costmap.grid
    rows, cols = g.shape
    c, s = math.cos(g.yaw), math.sin(g.yaw)
    uv = np.floor((pts - g.origin) @ np.array([[c, -s], [s, c]]) / np.array([g.resolution, g.resolution_y]))
    c0 = np.minimum(np.maximum(uv[:, 0], 0), cols - 2).astype(np.intp)
    r0 = np.minimum(np.maximum(uv[:, 1], 0), rows - 2).astype(np.intp)
    out = np.empty((len(pts), _PATCH))
    out[:, 0], out[:, 1], out[:, 2:] = c0, r0, corners[r0, c0]
    return out


def optimize(
    costmap: CostMap,
    guess: np.ndarray,
    state: np.ndarray,
    params: OptimizerParams | None = None,
    h: float = 0.1,
) -> OptResult:
    """Minimise J from the interpreter's guess.

    Args:
        costmap: the vehicle's cost map (its v_des, obstacles and stop lines must have N rows/steps).
        guess: (N, 2) [m] initial trajectory at t + h .. t + N h.
        state: (4,) current (x [m], y [m], yaw [rad], v [m/s]).
        params: weights, cost parameters and limits.
        h: step between points [s].

    Returns:
        The result; on a non-finite cost or a solver error it is the guess with success False and the
        reason in `status`.
    """
    return optimize_many([(costmap, guess, state)], params, h)[0]


def optimize_many(problems: list[tuple[CostMap, np.ndarray, np.ndarray]], params: OptimizerParams | None = None,
                  h: float = 0.1) -> list[OptResult]:
    """`optimize` of many (costmap, guess, state) problems (e.g. every mode of every vehicle of a round) in one solve.

    The problems form one block-diagonal least-squares problem: Levenberg-Marquardt runs on every block
    in lockstep, each block with its own damping, step acceptance and stopping (exactly its `optimize`
    iterations), and each round of damped normal equations of all blocks is one banded LAPACK solve.
    The results equal `optimize` one problem at a time.
    """
    p = params or OptimizerParams()
    runs = [_solve(*_setup(cm, g, st, p, h), p) for cm, g, st in problems]
    out: list[OptResult | None] = [None] * len(runs)
    asks: dict[int, tuple] = {}

    def advance(i: int, value=None) -> None:
        try:
            asks[i] = runs[i].throw(value) if isinstance(value, Exception) else runs[i].send(value)
        except StopIteration as stop:
            out[i] = stop.value

    for i in range(len(runs)):
        advance(i)
    while asks:
        batch, asks = asks, {}
        for i, step in zip(batch, _solve_banded_many(list(batch.values()))):
            advance(i, step)
    return out


def _setup(costmap: CostMap, guess: np.ndarray, state: np.ndarray, p: OptimizerParams, h: float):
    """The cached problem of this size, the problem's own parameter vector, its term scales and the guess."""
    guess = np.asarray(guess, dtype=float)
    n = len(guess)
    if guess.shape != (n, 2) or n < 2 or not np.all(np.isfinite(guess)):
        raise ValueError(f"guess has shape {guess.shape}; expected a finite (N, 2) array with N >= 2")
    if costmap.v_des.shape != (n, 2):
        raise ValueError(f"costmap.v_des has shape {costmap.v_des.shape}; expected ({n}, 2) like the guess")
    m = _bucket(min(len(costmap.obstacles), p.max_agents), p.max_agents)
    s = _bucket(min(len(costmap.stop_points), p.max_stop_lines), p.max_stop_lines)
    prob = _problem(n, h, m, s)
    pp = np.zeros_like(prob.p)
    st = np.asarray(state, dtype=float)
    x0 = st[:2]
    prob.put(pp, "anchor", np.concatenate([x0 - h * st[3] * np.array([math.cos(st[2]), math.sin(st[2])]), x0]))
    g = costmap.grid
    prob.put(pp, "grid", [g.origin[0], g.origin[1], math.cos(g.yaw), math.sin(g.yaw), 1.0 / g.resolution,
                      1.0 / g.resolution_y])
    k = min(m, len(costmap.obstacles))
    obs = np.zeros((m, n, 2))
    odir = np.zeros((m, n, 2))
    odir[..., 0] = 1.0
    omask = np.zeros((m, n))
    follow = np.zeros(m)
    obs[:k], odir[:k], omask[:k], follow[:k] = costmap.obstacles[:k], costmap.obstacle_dirs[:k], 1.0, costmap.obstacle_follow[:k]
    prob.put(pp, "obs", obs.transpose(2, 1, 0))  # F-order ravel: coordinate fastest, then step, then agent
    prob.put(pp, "odir", odir.transpose(2, 1, 0))
    prob.put(pp, "omask", omask.T)
    prob.put(pp, "follow", follow)
    ks = min(s, len(costmap.stop_points))
    stop = np.zeros((4, s))
    smask = np.zeros((n, s))
    if ks:
        stop[:2, :ks] = costmap.stop_points[:ks].T
        stop[2:, :ks] = costmap.stop_dirs[:ks].T
        until = np.array(costmap.stop_until[:ks] if len(costmap.stop_until) >= ks else [math.inf] * ks, dtype=float)
        smask[:, :ks] = h * np.arange(1, n + 1)[:, None] < until[None, :]  # point k is at t + k h
    prob.put(pp, "stop", stop)
    prob.put(pp, "smask", smask)
    prob.put(pp, "vdes", costmap.v_des.T)
    w, c = p.weights, p.cost
    scales = np.sqrt(h * np.array([
        w["g"] * c.alpha_solid, w["g"] * c.alpha_broken, w["s"] * c.alpha_static, w["d"] * c.alpha_moving,
        w["r"] * c.alpha_red, w["v"], w["k"] * c.alpha_kappa, w["a"] * c.alpha_accel,
    ]))
    prob.put(pp, "scalar", [getattr(c, name) for name in _SCALARS])
    return prob, pp, costmap, guess, scales


_PBSV = get_lapack_funcs("pbsv", (np.zeros(1),))


def _damped(ab: np.ndarray, lam: float) -> np.ndarray:
    """H + lam diag(H) (with a small floor) of the banded Gauss-Newton matrix H in upper band storage."""
    ab = ab.copy()
    d = ab[-1]
    ab[-1] = d + lam * (d + 1e-9 + 1e-6 * d.max())
    return ab


def _solve_banded(ab: np.ndarray, rhs: np.ndarray, lam: float) -> np.ndarray:
    """Solve (H + lam diag(H)) dx = rhs for the banded SPD Gauss-Newton matrix H in upper band storage (LAPACK pbsv)."""
    _, x, info = _PBSV(_damped(ab, lam), rhs, lower=0, overwrite_ab=1, overwrite_b=0)
    if info != 0:
        raise np.linalg.LinAlgError(f"pbsv info {info}: damped J^T J is not positive definite")
    return x


def _solve_banded_many(asks: list[tuple[np.ndarray, np.ndarray, float]]) -> list:
    """The steps of many damped systems (ab, rhs, lam) as one block-diagonal banded solve.

    The blocks' band storages side by side are the band of the block-diagonal matrix (the entries that
    would couple two blocks are the unused corner of each block's storage, zero), so the Cholesky
    factorisation of each block is the one it gets alone. If a block is not positive definite, every
    block is solved on its own: a LinAlgError for that one, its step for the others.
    """
    if len(asks) == 1:
        ab, rhs, lam = asks[0]
        try:
            return [_solve_banded(ab, rhs, lam)]
        except np.linalg.LinAlgError as exc:
            return [exc]
    _, x, info = _PBSV(np.concatenate([_damped(ab, lam) for ab, _, lam in asks], axis=1),
                       np.concatenate([rhs for _, rhs, _ in asks]), lower=0, overwrite_ab=1, overwrite_b=0)
    if info != 0:
        return [step for a in asks for step in _solve_banded_many([a])]
    return np.split(x, np.cumsum([len(rhs) for _, rhs, _ in asks])[:-1])


class _Fallback(Exception):
    """The solve cannot go on; the message says why."""


def _levenberg_marquardt(prob: _Problem, load, x: np.ndarray, max_iter: int, tol: float, atol: float):
    """Minimise the loaded problem from x; returns (x, cost, terms, iterations, status). Never raises cost.

    A generator: each damped system (J^T J, -J^T r, lambda) is yielded, and its step (or the LinAlgError of
    the solve) is sent back, so `optimize_many` solves the systems of many problems together.
    """
    load(x)
    f, terms, hess, grad = prob.full()
    if not math.isfinite(f):
        raise _Fallback("non-finite cost at the initial guess")
    lam, it, status = _LAM0, 0, "max_iter"
    for it in range(1, max_iter + 1):
        if f <= atol or np.max(np.abs(grad)) <= 1e-9 * max(1.0, f):
            it -= 1
            status = "converged: zero cost" if f <= atol else "converged: zero gradient"
            break
        for _ in range(8):
            step = yield hess, -grad, lam
            if not np.all(np.isfinite(step)):
                raise _Fallback("non-finite step")
            load(x + step)
            f_new = prob.cost()[0]
            if math.isfinite(f_new) and f_new < f:
                break
            lam *= _LAM_UP
        else:
            status = "converged: no decreasing step"
            break
        x = x + step
        decrease = f - f_new
        f, terms, hess, grad = prob.full()
        lam = max(lam / _LAM_DOWN, 1e-7)
        if decrease <= tol * f + 0.01 * atol or np.max(np.abs(step)) < 1e-5:
            status = "converged"
            break
    return x, f, terms, it, status


def _solve(prob: _Problem, pp: np.ndarray, costmap: CostMap, guess: np.ndarray, scales: np.ndarray,
           p: OptimizerParams):
    """Two phases: the map terms alone (half the iterations), then every term from the better start.

    The nonholonomic residuals are finite differences (stiff, 1/h^2); with them active from the start
    the Gauss-Newton steps that pull points back over a boundary keep violating them and stall. A
    generator returning the OptResult (see `_levenberg_marquardt`); problems of one size share the
    casadi buffers, so `load` puts this problem's whole parameter vector `pp` before each evaluation.
    """
    n = len(guess)
    corners = _corners(costmap)
    a, b = prob.layout["patch"]
    sa, sb = prob.layout["scale"]

    def load(xv):
        prob.x[:] = xv
        pp[a:b] = _patches(costmap, corners, xv.reshape(n, 2)).reshape(-1)
        prob.p[:] = pp

    bad = [k for k in FIELDS if not np.all(np.isfinite(costmap.fields[k]))]
    if bad:
        return OptResult(guess.copy(), {t: math.nan for t in TERMS}, 0, f"fallback: non-finite cost-map field {bad}", False)
    try:
        x0 = guess.reshape(-1).copy()
        pp[sa:sb] = scales
        load(x0)
        f0, terms0 = prob.cost()
        if not math.isfinite(f0):
            raise _Fallback("non-finite cost at the initial guess")
        it1, start = 0, x0
        nonholonomic = scales[_SCALES.index("k")] > 0 or scales[_SCALES.index("a")] > 0
        map_cost = f0 - terms0[TERMS.index("k")] - terms0[TERMS.index("a")]
        if nonholonomic and p.max_iter >= 2 and map_cost > p.atol:
            map_only = scales.copy()
            map_only[[_SCALES.index("k"), _SCALES.index("a")]] = 0.0
            pp[sa:sb] = map_only
            x1, _, _, it1, _ = yield from _levenberg_marquardt(prob, load, x0, p.max_iter // 2, p.tol, p.atol)
            pp[sa:sb] = scales
            load(x1)
            if prob.cost()[0] < f0:
                start = x1
        x, f, terms, it2, status = yield from _levenberg_marquardt(prob, load, start, p.max_iter - it1, p.tol, p.atol)
        return OptResult(x.reshape(n, 2), dict(zip(TERMS, map(float, terms))), it1 + it2, status, True, f0)
    except (_Fallback, np.linalg.LinAlgError, ValueError, RuntimeError) as e:
        return OptResult(guess.copy(), {t: math.nan for t in TERMS}, 0, f"fallback: {type(e).__name__}: {e}", False)


def trajectory_cost(costmap: CostMap, trajectory: np.ndarray, state: np.ndarray,
                    params: OptimizerParams | None = None, h: float = 0.1) -> dict[str, float]:
    """Weighted cost per term of a given trajectory (N, 2) under a cost map (no optimization)."""
    p = params or OptimizerParams()
    res = optimize(costmap, trajectory, state, replace(p, max_iter=0), h)
    return res.cost_per_term
