"""Calibration of the contact parameters of (13)-(15) (the dashpot's damping ratio h of (15),
Young's modulus E, and where useful the friction coefficient mu and the force scale e_n) to
observed stone trajectories, by gradient descent through the whole simulation: the rigid
motion (8)-(9), the DEM contacts (12)-(15) and, in water, the coupled fluid (1)-(7), (10)-(11).

Pieces:

- ``Observations`` and ``load_observations``: measured trajectories (time, stone id,
  position, optional quaternion) from CSV or HDF5, units checked.
- ``trajectory_rollout``: a differentiable rollout that records the stones' positions (and
  orientations) every ``record_every`` steps, for a dry DEM scene (``stones.dem``) or a
  coupled one (``step.make_step``).
- ``trajectory_loss``: the mean squared distance between observed and simulated positions,
  the simulation interpolated linearly to the observation times (which need not fall on
  steps), over a length scale.
- ``Log`` and ``Bounded``: the transformed space the optimiser works in (log for E and e_n, a
  logistic map onto (lo, hi) for h and mu), so every step stays physical.
- ``calibrate``: an optax loop whose step is one ``eqx.filter_jit`` program (it never
  retraces), returning the fitted values with the loss and parameter histories.

Gradient horizon. ``checkpoint="sqrt"`` (default) is full backpropagation with two-level
checkpointing: the rollout is cut into about sqrt(N) segments whose starting states are kept,
and one segment at a time is recomputed in reverse, so memory grows like sqrt(N) states and
the time like one extra forward pass. ``"step"`` keeps every step's state (memory ~ N, no
recomputation beyond a step's internals); ``None`` keeps everything (small rollouts only).
``window=K`` truncates the gradient to windows of K steps (the state's gradient is stopped
at each window's start): use it for long rollouts of chaotic motion (a stone bouncing over a
rough bed for many impacts), where full gradients grow with the horizon and stop being
informative; use the full gradient where the trajectory depends smoothly on the parameters
over the whole horizon (a few impacts, settling, a twin experiment of a few bounces).
"""
from __future__ import annotations

import csv
import dataclasses
import functools
import math
import pathlib

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

# ----------------------------------------------------------------------------------------
# Observations
# ----------------------------------------------------------------------------------------

_TIME_UNITS = {"s": 1.0, "ms": 1e-3}
_LENGTH_UNITS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}


@dataclasses.dataclass(frozen=True)
class Observations:
    """Observed trajectories, SI: t (T,) [s], stone (T,) stone index, x (T, 3) [m], and q
    (T, 4) unit quaternions (w, x, y, z) or None."""

    t: np.ndarray
    stone: np.ndarray
    x: np.ndarray
    q: np.ndarray | None = None

    def __post_init__(self):
        t = np.asarray(self.t, float).reshape(-1)
        stone = np.asarray(self.stone).reshape(-1)
        x = np.asarray(self.x, float)
        n = t.shape[0]
        if n == 0:
            raise ValueError("Observations: no rows")
        if stone.shape != (n,) or x.shape != (n, 3):
            raise ValueError(f"Observations: t {t.shape}, stone {stone.shape}, x {x.shape}: must be (T,), (T,), (T, 3)")
        if not np.all(np.isfinite(t)) or not np.all(np.isfinite(x)):
            raise ValueError("Observations: t and x must be finite (a NaN or inf in the file?)")
        if not np.all(stone == np.round(stone)) or stone.min() < 0:
            raise ValueError(f"Observations.stone: must be integers >= 0; got range [{stone.min()}, {stone.max()}]")
        stone = stone.astype(np.int32)
        q = None
        if self.q is not None:
            q = np.asarray(self.q, float)
            if q.shape != (n, 4) or not np.all(np.isfinite(q)):
                raise ValueError(f"Observations.q: shape {q.shape}: must be finite (T, 4) quaternions")
            norm = np.linalg.norm(q, axis=1)
            if np.any(norm < 1e-12):
                raise ValueError(f"Observations.q: row {int(np.argmin(norm))} is a zero quaternion")
            q = q / norm[:, None]
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "stone", stone)
        object.__setattr__(self, "x", x)
        object.__setattr__(self, "q", q)

    @property
    def n_stones(self) -> int:
        return int(self.stone.max()) + 1


def _units(where, kind, value, table):
    if value not in table:
        raise ValueError(f"{where}: {kind} unit {value!r}: must be one of {list(table)}")
    return table[value]


def load_observations(path) -> Observations:
    """Observed trajectories from a CSV or HDF5 file (by suffix: .csv, .h5/.hdf5).

    CSV: a header row with the columns t, stone, x, y, z and optionally qw, qx, qy, qz (any
    order; other columns are ignored); '#' lines are comments, and a comment
    ``# units: t=ms, x=mm`` sets the units (default s and m; t in s or ms, x in m, cm or
    mm). HDF5: datasets ``t`` (T,), ``stone`` (T,), ``x`` (T, 3) and optionally ``q`` (T, 4),
    with attributes ``t_units`` and ``x_units`` on the file (defaults s, m)."""
    p = pathlib.Path(path)
    if not p.exists():
        raise ValueError(f"{p}: no such file")
    suffix = p.suffix.lower()
    if suffix == ".csv":
        return _load_csv(p)
    if suffix in (".h5", ".hdf5"):
        return _load_hdf5(p)
    raise ValueError(f"{p}: unknown suffix {p.suffix!r}: must be .csv, .h5 or .hdf5")


def _load_csv(p):
    units = {"t": "s", "x": "m"}
    lines = []
    for line in p.read_text().splitlines():
        s = line.strip()
        if s.startswith("#"):
            body = s.lstrip("#").strip()
            if body.lower().startswith("units:"):
                for item in body[6:].split(","):
                    if "=" not in item:
                        raise ValueError(f"{p}: units comment {s!r}: write it as '# units: t=s, x=m'")
                    k, v = (w.strip() for w in item.split("=", 1))
                    if k not in units:
                        raise ValueError(f"{p}: units comment names {k!r}: only t and x take units")
                    units[k] = v
        elif s:
            lines.append(s)
    st = _units(p, "time", units["t"], _TIME_UNITS)
    sx = _units(p, "length", units["x"], _LENGTH_UNITS)
    if not lines:
        raise ValueError(f"{p}: no header row")
    reader = csv.reader(lines)
    header = [h.strip() for h in next(reader)]
    need = ["t", "stone", "x", "y", "z"]
    missing = [c for c in need if c not in header]
    if missing:
        raise ValueError(f"{p}: header {header} lacks the columns {missing} (need t, stone, x, y, z)")
    qcols = ["qw", "qx", "qy", "qz"]
    has_q = [c in header for c in qcols]
    if any(has_q) and not all(has_q):
        raise ValueError(f"{p}: quaternion columns must be all of {qcols} or none; got {[c for c in qcols if c in header]}")
    cols = need + (qcols if all(has_q) else [])
    idx = [header.index(c) for c in cols]
    rows = []
    for k, row in enumerate(reader, start=2):
        if len(row) != len(header):
            raise ValueError(f"{p}: data row {k} has {len(row)} fields; the header has {len(header)}")
        try:
            rows.append([float(row[i]) for i in idx])
        except ValueError:
            raise ValueError(f"{p}: data row {k}: a value is not a number: {row}") from None
    if not rows:
        raise ValueError(f"{p}: no data rows")
    a = np.asarray(rows)
    return Observations(t=a[:, 0] * st, stone=a[:, 1], x=a[:, 2:5] * sx, q=a[:, 5:9] if all(has_q) else None)


def _load_hdf5(p):
    import h5py
    with h5py.File(p, "r") as f:
        for name in ("t", "stone", "x"):
            if name not in f:
                raise ValueError(f"{p}: no dataset {name!r} (need t, stone, x; optionally q)")
        st = _units(p, "time", str(f.attrs.get("t_units", "s")), _TIME_UNITS)
        sx = _units(p, "length", str(f.attrs.get("x_units", "m")), _LENGTH_UNITS)
        t, stone, x = np.asarray(f["t"]), np.asarray(f["stone"]), np.asarray(f["x"])
        q = np.asarray(f["q"]) if "q" in f else None
    return Observations(t=t * st, stone=stone, x=np.asarray(x, float) * sx, q=q)


def save_observations(path, obs: Observations) -> None:
    """Write ``obs`` as CSV or HDF5 (by suffix), SI units; ``load_observations`` reads it back."""
    p = pathlib.Path(path)
    if p.suffix.lower() in (".h5", ".hdf5"):
        import h5py
        with h5py.File(p, "w") as f:
            f.attrs["t_units"], f.attrs["x_units"] = "s", "m"
            f["t"], f["stone"], f["x"] = obs.t, obs.stone, obs.x
            if obs.q is not None:
                f["q"] = obs.q
        return
    header = "t,stone,x,y,z" + (",qw,qx,qy,qz" if obs.q is not None else "")
    with open(p, "w") as fh:
        fh.write("# units: t=s, x=m\n" + header + "\n")
        for k in range(obs.t.shape[0]):
            vals = [repr(float(obs.t[k])), str(int(obs.stone[k]))] + [repr(float(v)) for v in obs.x[k]]
            if obs.q is not None:
                vals += [repr(float(v)) for v in obs.q[k]]
            fh.write(",".join(vals) + "\n")


# ----------------------------------------------------------------------------------------
# Rollout and loss
# ----------------------------------------------------------------------------------------

def _segments(n, checkpoint):
    """(outer, inner) with outer * inner >= n: about sqrt(n) segments of sqrt(n) records."""
    if checkpoint == "sqrt":
        inner = max(1, math.isqrt(n))
        return -(-n // inner), inner
    return 1, n


def trajectory_rollout(step, n_records: int, record_every: int = 1, *, checkpoint="sqrt", window=None):
    """``f(state, params) -> (t (S,), x (S, B, 3), q (S, B, 4))``: ``n_records`` records, one
    every ``record_every`` calls of ``step(state, params) -> state`` (S = n_records + 1, the
    start included). ``step`` is a coupled step (``make_step(config)``: stones in
    ``state.stones``) or a dry DEM step (``lambda s, p: advance(s, p, dt)``).

    ``checkpoint``: "sqrt" (default; memory ~ sqrt of the records), "step" or None (module
    docstring). ``window``: stop the state's gradient every ``window`` records (truncated
    horizon), or None."""
    if checkpoint not in ("sqrt", "step", None):
        raise ValueError(f"checkpoint = {checkpoint!r}: must be 'sqrt', 'step' or None")
    for name, v in (("n_records", n_records), ("record_every", record_every)):
        if not (isinstance(v, int) and v >= 1):
            raise ValueError(f"{name} = {v!r}: must be an integer >= 1")
    if window is not None and not (isinstance(window, int) and window >= 1):
        raise ValueError(f"window = {window!r}: must be an integer >= 1 or None")

    def observe(state):
        body = state.stones.body if hasattr(state, "stones") else state.body
        return state.t, body.x, body.q

    def record(carry, params):
        state, k = carry
        if window is not None:
            state = jax.lax.cond(k % window == 0, jax.lax.stop_gradient, lambda s: s, state)
        body = jax.checkpoint(step) if checkpoint == "step" else step
        state = jax.lax.fori_loop(0, record_every, lambda _, s: body(s, params), state) if record_every > 1 \
            else body(state, params)
        return (state, k + 1), observe(state)

    outer, inner = _segments(n_records, checkpoint)

    def segment(carry, params):
        return jax.lax.scan(lambda c, _: record(c, params), carry, None, length=inner)

    if checkpoint == "sqrt":
        segment = jax.checkpoint(segment)

    def f(state, params):
        start = observe(state)
        _, out = jax.lax.scan(lambda c, _: segment(c, params), (state, jnp.int32(0)), None, length=outer)
        out = jax.tree_util.tree_map(lambda a: a.reshape((outer * inner,) + a.shape[2:])[:n_records], out)
        return jax.tree_util.tree_map(lambda s, o: jnp.concatenate([s[None], o]), start, out)

    return f


def interpolate(t_sim, x_sim, t_obs, stone):
    """Simulated positions (S, B, 3) at the observation times (T,) of ``stone`` (T,), linear
    in time between records (held at the ends)."""
    j = jnp.clip(jnp.searchsorted(t_sim, t_obs, side="right") - 1, 0, t_sim.shape[0] - 2)
    w = jnp.clip((t_obs - t_sim[j]) / (t_sim[j + 1] - t_sim[j]), 0.0, 1.0)[:, None]
    return (1.0 - w) * x_sim[j, stone] + w * x_sim[j + 1, stone]


def trajectory_loss(t_sim, x_sim, obs: Observations, scale: float = 1.0, q_sim=None, q_weight: float = 0.0):
    """Mean over observations of |x_sim(t) - x_obs|^2 / scale^2 [-], plus ``q_weight`` times
    the mean orientation misfit 1 - (q_sim . q_obs)^2 (zero for equal rotations, either sign
    of q) where both have orientations."""
    x = interpolate(t_sim, x_sim, jnp.asarray(obs.t), jnp.asarray(obs.stone))
    loss = jnp.mean(jnp.sum((x - jnp.asarray(obs.x)) ** 2, axis=-1)) / scale ** 2
    if q_weight and obs.q is not None and q_sim is not None:
        q = interpolate(t_sim, q_sim, jnp.asarray(obs.t), jnp.asarray(obs.stone))
        q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
        loss = loss + q_weight * jnp.mean(1.0 - jnp.sum(q * jnp.asarray(obs.q), axis=-1) ** 2)
    return loss


# ----------------------------------------------------------------------------------------
# Parameter spaces and the optimiser loop
# ----------------------------------------------------------------------------------------

class Log(eqx.Module):
    """x = exp(theta): a positive parameter (E, e_n)."""

    def forward(self, theta):
        return jnp.exp(theta)

    def inverse(self, x):
        x = float(x)
        if not x > 0:
            raise ValueError(f"Log: value {x!r} must be > 0")
        return math.log(x)


class Bounded(eqx.Module):
    """x = lo + (hi - lo) sigmoid(theta): a parameter in (lo, hi) (h in (0, 1), mu)."""

    lo: float
    hi: float

    def forward(self, theta):
        return self.lo + (self.hi - self.lo) * jax.nn.sigmoid(theta)

    def inverse(self, x):
        x = float(x)
        if not self.lo < x < self.hi:
            raise ValueError(f"Bounded: value {x!r} must be in ({self.lo}, {self.hi})")
        u = (x - self.lo) / (self.hi - self.lo)
        return math.log(u / (1.0 - u))


TRANSFORMS = {"h": Bounded(0.0, 1.0), "E": Log(), "mu": Bounded(0.0, 2.0), "e_n": Log(), "E_wall": Log()}


def with_contact(params, values: dict):
    """``params`` (coupled ``Params`` or dry ``DEMParams``) with the contact fields in
    ``values`` replaced (E, h, mu, e_n, E_wall, ...)."""
    coupled = hasattr(params, "dx")
    dem = params.stones if coupled else params
    dem = dataclasses.replace(dem, contact=dataclasses.replace(dem.contact, **values))
    return dataclasses.replace(params, stones=dem) if coupled else dem


def _fit_setup(init, steps, transforms, what):
    """Checked (transforms, sorted names) of a fit of the parameters in ``init``."""
    if not init:
        raise ValueError(f"init: name at least one {what}")
    if not (isinstance(steps, int) and steps >= 1):
        raise ValueError(f"steps = {steps!r}: must be an integer >= 1")
    transforms = {**TRANSFORMS, **(transforms or {})}
    for name in init:
        if name not in transforms:
            raise ValueError(f"init[{name!r}]: no transform for this parameter; give one in transforms=")
    return transforms, sorted(init)


class CalibrationResult(eqx.Module):
    """Fitted values, the loss history (steps,) and the parameter history {name: (steps,)},
    each entry the value at which that step's loss was evaluated."""

    values: dict
    loss: jax.Array
    history: dict


def calibrate(rollout, state, params, obs: Observations, init: dict, *, steps: int = 100, optimizer=None,
              transforms=None, scale: float = 1.0, q_weight: float = 0.0) -> CalibrationResult:
    """Fit the contact parameters named in ``init`` (start values, SI) so that
    ``rollout(state, params)`` (``trajectory_rollout``) matches ``obs``.

    The optimiser (default ``optax.adam(0.05)``) works on theta = transform^-1(value)
    (``TRANSFORMS``: log E, logit h, ...); its step is one compiled program."""
    transforms, names = _fit_setup(init, steps, transforms, "contact parameter to fit (h, E, mu, e_n, ...)")
    for name in init:
        if name not in {f.name for f in dataclasses.fields(params.stones.contact if hasattr(params, "dx")
                                                          else params.contact)}:
            raise ValueError(f"init[{name!r}]: not a field of ContactParams")
    theta = {k: jnp.asarray(transforms[k].inverse(init[k]), jnp.result_type(float)) for k in names}
    optimizer = optimizer or optax.adam(0.05)
    opt_state = optimizer.init(theta)
    step_fn = make_calibration_step(rollout, obs, {k: transforms[k] for k in names}, optimizer, scale, q_weight)
    losses, hist = [], {k: [] for k in names}
    for _ in range(steps):
        values = {k: transforms[k].forward(theta[k]) for k in names}
        theta, opt_state, loss = step_fn(theta, opt_state, state, params)
        losses.append(loss)
        for k in names:
            hist[k].append(values[k])
    final = {k: float(transforms[k].forward(theta[k])) for k in names}
    return CalibrationResult(values=final, loss=jnp.stack(losses), history={k: jnp.stack(v) for k, v in hist.items()})


def make_calibration_step(rollout, obs, transforms, optimizer, scale=1.0, q_weight=0.0):
    """The compiled step ``(theta, opt_state, state, params) -> (theta, opt_state, loss)``."""

    def loss_fn(theta, state, params):
        values = {k: tr.forward(theta[k]) for k, tr in transforms.items()}
        t, x, q = rollout(state, with_contact(params, values))
        return trajectory_loss(t, x, obs, scale, q, q_weight)

    @eqx.filter_jit
    @eqx.debug.assert_max_traces(max_traces=1)
    def step(theta, opt_state, state, params):
        loss, g = jax.value_and_grad(loss_fn)(theta, state, params)
        updates, opt_state = optimizer.update(g, opt_state, theta)
        return optax.apply_updates(theta, updates), opt_state, loss

    return step


# ----------------------------------------------------------------------------------------
# Least squares with forward-mode Jacobians (few parameters, many residuals)
# ----------------------------------------------------------------------------------------

class LeastSquaresResult(eqx.Module):
    """Fitted values {name: float}; their standard errors {name: float} and correlation
    matrix (P, P) (names in sorted order) from the curvature J^T J at the optimum, scaled by
    the residual variance; the cost history (iterations + 1,) (half the sum of squared
    residuals, the start included); the residuals (N,) and Jacobian (N, P) in theta at the
    optimum; the iterations taken; the values after each accepted iteration {name: (accepted
    iterations + 1,)}, the start included."""

    values: dict
    std: dict
    correlation: np.ndarray
    cost: np.ndarray
    residuals: np.ndarray
    jacobian: np.ndarray
    iterations: int
    history: dict


def least_squares(residuals, init: dict, *, transforms=None, steps: int = 20, damping: float = 1e-2,
                  tol: float = 1e-6, args=()) -> LeastSquaresResult:
    """Levenberg-Marquardt fit of the parameters named in ``init`` minimising
    1/2 |residuals(values)|^2, ``residuals`` a JAX function of {name: value} returning (N,).

    Each iteration costs one forward-mode Jacobian (``jax.jacfwd``: P tangents carried along
    one forward run, memory independent of the rollout's length, no checkpointing), against
    the many reverse-mode gradients a first-order optimiser needs; for P of a few and a
    smooth loss it converges in a handful of iterations. The parameters live in the
    transformed space of ``TRANSFORMS`` (log E, logit h; a ``transforms`` entry overrides or
    adds one: an identity for an unbounded nuisance parameter is ``Affine()``). The standard
    errors are those of the linearised model (delta method): s^2 (J^T J)^-1 with
    s^2 = |r|^2 / (N - P), mapped through the transforms' slopes; they mean something when
    the residuals are independent and of equal spread, which a digitised curve only roughly is.
    Stops when the relative drop of the cost is below ``tol`` or after ``steps`` iterations.
    ``args``: arrays passed on as ``residuals(values, *args)``, traced, so that calls with new
    values of them (a growing horizon's weights, new observations) reuse the compiled programs."""
    transforms, names = _fit_setup(init, steps, transforms, "parameter to fit")
    fwd = lambda th: {k: transforms[k].forward(th[i]) for i, k in enumerate(names)}
    res_j, jac_j = _compiled(residuals, tuple(names), tuple(transforms[k] for k in names))
    res = lambda th: res_j(th, *args)
    jac = lambda th: jac_j(th, *args)
    theta = jnp.asarray([transforms[k].inverse(init[k]) for k in names], jnp.result_type(float))
    r = np.asarray(res(theta))
    if not np.all(np.isfinite(r)):
        raise ValueError(f"least_squares: residuals at the start {init} are not finite")
    cost = [0.5 * float(r @ r)]
    path = [theta]
    lam, it = damping, 0
    J = np.asarray(jac(theta))
    for it in range(1, steps + 1):
        A, g = J.T @ J, J.T @ r
        while True:
            delta = np.linalg.lstsq(A + lam * np.diag(np.diag(A) + 1e-12 * np.trace(A)), -g, rcond=None)[0]
            trial = theta + jnp.asarray(delta, theta.dtype)
            r_new = np.asarray(res(trial))
            c_new = 0.5 * float(r_new @ r_new) if np.all(np.isfinite(r_new)) else np.inf
            if c_new < cost[-1]:
                lam = max(lam / 3.0, 1e-9)
                break
            lam *= 4.0
            if lam > 1e9:
                break
        if not c_new < cost[-1]:
            break
        drop = (cost[-1] - c_new) / cost[-1]
        theta, r = trial, r_new
        cost.append(c_new)
        path.append(theta)
        J = np.asarray(jac(theta))
        if drop < tol:
            break
    n, p = J.shape
    s2 = float(r @ r) / max(n - p, 1)
    cov = s2 * np.linalg.pinv(J.T @ J)
    slope = np.asarray(jax.jacfwd(lambda th: jnp.stack([fwd(th)[k] for k in names]))(theta)).diagonal()
    std_theta = np.sqrt(np.diag(cov))
    with np.errstate(invalid="ignore", divide="ignore"):      # nan where a parameter leaves the residuals alone
        corr = cov / np.outer(std_theta, std_theta)
    values = {k: float(v) for k, v in fwd(theta).items()}
    history = {k: np.asarray([float(fwd(th)[k]) for th in path]) for k in names}
    return LeastSquaresResult(values=values, std={k: float(abs(slope[i]) * std_theta[i]) for i, k in enumerate(names)},
                              correlation=corr, cost=np.asarray(cost), residuals=r, jacobian=J, iterations=it,
                              history=history)


@functools.lru_cache(maxsize=8)
def _compiled(residuals, names, transforms):
    """jit(residuals) and jit(jacfwd(residuals)) in theta, for the last few functions and
    transforms (a second fit of the same residuals compiles nothing)."""
    fwd = lambda th: {k: tr.forward(th[i]) for i, (k, tr) in enumerate(zip(names, transforms))}
    f = lambda th, *a: residuals(fwd(th), *a)
    return jax.jit(f), jax.jit(jax.jacfwd(f))


class Affine(eqx.Module):
    """x = offset + scale theta: an unbounded parameter (a nuisance initial velocity)."""

    offset: float = 0.0
    scale: float = 1.0

    def forward(self, theta):
        return self.offset + self.scale * theta

    def inverse(self, x):
        return (float(x) - self.offset) / self.scale


class LogBounded(eqx.Module):
    """x = exp(log lo + (log hi - log lo) sigmoid(theta)): a positive parameter in (lo, hi),
    log-spaced (E where the DEM substep was chosen for E <= hi)."""

    lo: float
    hi: float

    def forward(self, theta):
        a, b = math.log(self.lo), math.log(self.hi)
        return jnp.exp(a + (b - a) * jax.nn.sigmoid(theta))

    def inverse(self, x):
        x = float(x)
        if not self.lo < x < self.hi:
            raise ValueError(f"LogBounded: value {x!r} must be in ({self.lo}, {self.hi})")
        u = (math.log(x) - math.log(self.lo)) / (math.log(self.hi) - math.log(self.lo))
        return math.log(u / (1.0 - u))


def trajectory_residuals(rollout, state, params, obs: Observations, scale: float = 1.0):
    """``r(values, weights) -> (3 T,)``: (x_sim(t) - x_obs) / scale per observation and axis,
    each observation's three entries times its weight (T,), for ``least_squares``."""
    t_obs, stone, x_obs = jnp.asarray(obs.t), jnp.asarray(obs.stone), jnp.asarray(obs.x)

    def residuals(values, weights):
        t, x, _ = rollout(state, with_contact(params, values))
        return (weights[:, None] * (interpolate(t, x, t_obs, stone) - x_obs) / scale).ravel()

    return residuals


def fit_growing_horizon(rollout, state, params, obs: Observations, init: dict, *, horizons=(0.5, 0.75, 1.0),
                        scale: float = 1.0, steps: int = 30, transforms=None):
    """Levenberg-Marquardt (``least_squares``) on the observations up to a growing fraction of
    the observed time span, each stage starting from the last one's values: the first stage
    sees the first impacts only, where the trajectory depends smoothly on h and E, and brings
    the parameters close enough that the later impacts, whose positions depend on the
    parameters ever more sharply, do not lead the fit into a local minimum. One compiled
    residual and Jacobian serve every stage (the horizon enters as weights). Returns the last
    stage's ``LeastSquaresResult``, whose ``cost``, ``history`` and ``iterations`` run over
    every stage in turn (each stage's cost over its own horizon), and the values after each
    stage."""
    if not (horizons and all(0 < f <= 1 for f in horizons)):
        raise ValueError(f"horizons = {horizons!r}: fractions in (0, 1] of the observed time span")
    residuals = trajectory_residuals(rollout, state, params, obs, scale)
    t = np.asarray(obs.t, float)
    t0, span = t.min(), np.ptp(t)
    values, path, stages = dict(init), [], []
    for f in horizons:
        w = jnp.asarray(t <= t0 + f * span + 1e-12 * span, jnp.result_type(float))
        r = least_squares(residuals, values, steps=steps, transforms=transforms, args=(w,))
        values = r.values
        path.append(dict(values))
        stages.append(r)
    joined = {"cost": np.concatenate([s.cost for s in stages]), "iterations": sum(s.iterations for s in stages),
              "history": {k: np.concatenate([s.history[k] for s in stages]) for k in r.history}}
    return LeastSquaresResult(**{**{f.name: getattr(r, f.name) for f in dataclasses.fields(r)}, **joined}), path
