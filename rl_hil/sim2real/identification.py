"""Plant identification from logged runs: which QUBE the logs came from.

Given a rig's logged samples (angles θ, α at the control rate) and the voltages commanded, fit

- six physical parameters of the plant (``FITTED_PARAMETERS``: motor resistance, arm and pendulum
  damping, arm and pendulum length, arm mass). The dynamics see only the eight lumped coefficients of
  :class:`rl_hil.plants.qube.QubeConstants` up to one common scale, seven ratios; these six span six
  of those seven directions (the arm mass carries the arm's inertia against the pendulum's, which
  no other fitted value moves: without it a rig whose pendulum is 15 % heavier left its coupling
  ratio 7 % off and biased the rest), and the others (pendulum mass, rotor inertia, radii, K_t,
  K_b) stay at the start profile's values. So the fitted values are one parameter set that moves
  as the rig does, not each physical value: a rig whose masses differ from the profile's is fitted
  with its other values scaled to match (the ratios within 1–2 %, ``log_std`` of each value),
- arm Coulomb friction [N·m] and the voltage dead zone [V] (:mod:`rl_hil.plants.actuator`, the
  functions the virtual board's real-style profile runs),
- the transport delay from command to effect [s],

each with its standard error (``Identification.log_std``: Gauss–Newton at the fit, the windows as
the independent samples), from which a retraining draws its randomization ranges,

by **simulation error over short windows**: from each window's first sample the model
(:func:`rl_hil.plants.qube.rk4_step`, ``substeps`` RK4 steps per control period, the delayed,
dead-zoned voltage minus friction held per sub-step as the board does) predicts the angles of the
next ``horizon_steps`` samples, and the residual is the predicted minus the logged angle in
encoder counts. The window's initial velocities are fitted too (one pair per window, a sparse
Jacobian): a velocity estimated from quantized angles is too poor a start for a 0.2 s prediction,
and an error in it would bias the parameters.

Why these choices:

- Equation error (regressing measured accelerations on the model's terms) is linear and fast but
  the twice-differentiated encoder angles make its regressors noisy, and the estimate is biased;
  on real-style logs it was off by factors. Simulation error keeps the noise out of the model's
  terms; what is left is the noise on each window's first angles, which the fit takes as they were
  logged (0.5 counts of noise there biases a 0.2 s prediction little while the pendulum hangs, more
  near upright, where errors grow).
- The cost has local minima far from the truth (a plant whose pendulum damping is 60× another's is
  a long way in parameter space), so the fit starts from every named profile
  (``start_profiles``) and every delay in ``delay_steps`` on a subset of windows, and the best
  start's delay is then searched sub-step by sub-step (0.1 of a period at the default 10 sub-steps)
  by climbing from the screened one while the residual falls, on ``search_windows`` windows, and the
  final fit at that delay uses up to ``max_windows`` windows. A good fit's
  residual is at the encoder's quantization and noise (0.3–0.7 counts rms); ``rms_counts`` well
  above that says the model does not explain the logs.
- Only angles enter the residual: they are what the encoders measure; logged velocities are the
  HAL's estimates.

Everything here is plain numpy and scipy, without ROS or a bus; ``rl-hil identify`` reads the bags.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import coo_matrix, csr_matrix

from rl_hil.config.checks import ConfigError, require_int
from rl_hil.plants.actuator import coulomb_friction_volts, dead_zone
from rl_hil.plants.qube import PROFILES, QubeParameters, profile, rk4_step

FITTED_PARAMETERS = (
    "motor_resistance_ohm",
    "arm_damping_nms",
    "pendulum_damping_nms",
    "arm_length_m",
    "pendulum_length_m",
    "arm_mass_kg",
)
"""Physical parameters fitted, as log-factors on the start profile's values."""
LOG_FACTOR_BOUNDS = {
    "motor_resistance_ohm": 2.0,
    "arm_damping_nms": 5.0,
    "pendulum_damping_nms": 5.0,
    "arm_length_m": 1.0,
    "pendulum_length_m": 1.0,
    "arm_mass_kg": 1.0,
}
"""|log(fitted / start)| ≤ this: lengths within e (2.7×), resistance e² (7.4×), damping e⁵ (150×)."""
FRICTION_BOUNDS_NM = (1e-6, 0.05)
DEAD_ZONE_BOUNDS_V = (1e-4, 2.0)
MIN_WINDOWS = 2 * (len(FITTED_PARAMETERS) + 2)
"""A fit needs at least this many windows: twice the global unknowns."""
FD_STEP = 1.5e-8
"""Relative forward-difference step of the Jacobian (√ of float64's epsilon, scipy's default)."""
FRICTION_START_NM = 1e-3
DEAD_ZONE_START_V = 0.1


class IdentificationError(ValueError):
    """The logs cannot be fitted: too few usable windows, non-finite values, a bad option."""


@dataclass(frozen=True)
class IdentificationOptions:
    """How :func:`identify` fits; the defaults fit 10 minutes of 100 Hz logs in a minute or two."""

    horizon_steps: int = 20
    """Samples predicted from each window's start (0.2 s at 100 Hz)."""
    window_stride: int = 10
    """A window starts every this many samples."""
    max_windows: int = 600
    """At most this many windows in the final fit (evenly spread over the logs)."""
    screening_windows: int = 60
    """Windows of the screening fits (every start profile and delay)."""
    search_windows: int = 150
    """Windows of the fits of the sub-step delay search."""
    screening_evaluations: int = 40
    """Residual evaluations per screening fit (scipy ``max_nfev``)."""
    delay_steps: tuple[int, ...] = (0, 1, 2, 3, 4)
    """Whole-period delays screened; the best is refined to one sub-step (``refine_delay``)."""
    refine_delay: bool = True
    """Search the delay in sub-steps within one period of the best screened one; False keeps that one."""
    start_profiles: tuple[str, ...] = tuple(PROFILES)
    substeps: int = 10
    """RK4 steps per control period (the board runs 1 kHz physics under 100 Hz control)."""
    max_evaluations: int = 100
    """Residual evaluations per refinement fit (scipy ``max_nfev``)."""

    def __post_init__(self) -> None:
        require_int(self, "horizon_steps")
        require_int(self, "window_stride")
        for name in ("max_windows", "screening_windows", "search_windows"):
            require_int(self, name, minimum=MIN_WINDOWS)
        require_int(self, "substeps")
        require_int(self, "max_evaluations")
        require_int(self, "screening_evaluations")
        delays = tuple(self.delay_steps)
        if not delays or any(isinstance(d, bool) or not isinstance(d, int) or d < 0 for d in delays):
            raise ConfigError(f"IdentificationOptions.delay_steps must be integers >= 0, got {self.delay_steps!r}")
        object.__setattr__(self, "delay_steps", delays)
        starts = tuple(self.start_profiles)
        if not starts:
            raise ConfigError("IdentificationOptions.start_profiles must name at least one profile")
        for name in starts:
            try:
                profile(name)
            except ConfigError as error:
                raise ConfigError(f"IdentificationOptions.start_profiles: {error}") from None
        object.__setattr__(self, "start_profiles", starts)

    @property
    def longest_delay_steps(self) -> int:
        """Whole control periods of command history a window needs: the longest screened delay, plus
        one if the sub-step search may climb up to a period beyond it."""
        return max(self.delay_steps) + (1 if self.refine_delay else 0)


@dataclass(frozen=True)
class Candidate:
    """One fit: a screening fit, a step of the delay search or the final fit (tell them by ``windows``)."""

    start_profile: str
    delay_substeps: int
    windows: int
    rms_counts: float
    evaluations: int


@dataclass(frozen=True)
class Identification:
    """The fitted plant and actuator, and how well they explain the logs."""

    params: QubeParameters
    """The start profile with ``FITTED_PARAMETERS`` replaced by the fitted values (name "identified")."""
    start_profile: str
    coulomb_friction_nm: float
    dead_zone_v: float
    transport_delay_s: float
    rms_counts: float
    """Residual of the final fit, rms over all predicted angles [encoder counts]."""
    windows: int
    samples: int
    """Samples the windows cover (each counted once)."""
    wall_s: float
    candidates: tuple[Candidate, ...] = field(default_factory=tuple)
    log_std: dict[str, float] = field(default_factory=dict)
    """Standard error of each fitted value on a log scale (``FITTED_PARAMETERS``, then
    ``coulomb_friction_nm`` and ``dead_zone_v``): σ = 0.05 means about ±5 % (:meth:`_Model.global_log_std`)."""

    def __hash__(self) -> int:
        return hash((self.params, self.start_profile, self.transport_delay_s, self.rms_counts, self.windows))

    @property
    def encoder_noise_counts(self) -> float:
        """The encoder noise the residual leaves room for [counts]: a perfect model's residual is the
        logged angles' floor quantization (mean ½, variance 1/12: rms² = ⅓) plus the noise, so
        σ ≈ √(rms² − ⅓), 0 if the residual is below that. An estimate: the fit absorbs part of the
        noise (0.38 on a board with 0.5)."""
        return math.sqrt(max(0.0, self.rms_counts**2 - 1.0 / 3.0))

    def env_config(self, substep_s: float = 1e-3) -> dict[str, Any]:
        """The QUBE env config of a simulation of the identified rig: the plant as a parameter mapping,
        the delay (rounded to whole env sub-steps of ``substep_s``), dead zone and friction, and the
        rig's sensing (the encoders and the HAL's rates, with the noise the residual leaves room for)
        (:class:`rl_hil.envs.qube.QubeEnvConfig`). Merge it over a training config's env_config."""
        return {
            "plant": dataclasses.asdict(self.params),
            "transport_delay_s": round(self.transport_delay_s / substep_s) * substep_s,
            "dead_zone_v": self.dead_zone_v,
            "coulomb_friction_nm": self.coulomb_friction_nm,
            "encoder_observation": True,
            "encoder_noise_counts": round(self.encoder_noise_counts, 3),
        }

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready: fitted values, the start profile's values beside them, the lumped constants."""
        start = profile(self.start_profile)
        constants = self.params.constants()
        return {
            "start_profile": self.start_profile,
            "parameters": {
                name: {"fitted": getattr(self.params, name), "start": getattr(start, name)}
                for name in FITTED_PARAMETERS
            },
            "coulomb_friction_nm": self.coulomb_friction_nm,
            "dead_zone_v": self.dead_zone_v,
            "transport_delay_s": self.transport_delay_s,
            "log_std": dict(self.log_std),
            "constants_per_gravity_torque": {
                name: getattr(constants, name) / constants.gravity_torque for name in constants._fields
            },
            # Train or validate on the identified plant: env_config: {plant: <this mapping>} (QubeEnvConfig),
            # or on the identified rig, actuator effects included: env_config: <env_config>.
            "plant": dataclasses.asdict(self.params),
            "env_config": self.env_config(),
            "rms_counts": self.rms_counts,
            "windows": self.windows,
            "samples": self.samples,
            "wall_s": self.wall_s,
            "candidates": [c.__dict__ for c in self.candidates],
        }


@dataclass
class _Windows:
    """Window starts and the arrays they index (one contiguous run of samples per episode)."""

    starts: np.ndarray  # (W,) index of each window's first sample
    angles: np.ndarray  # (N, 2) θ, α [rad]
    volts: np.ndarray  # (N,) command of each sample [V]
    velocity_guess: np.ndarray  # (N, 2) central-difference velocities [rad/s]
    episode_ids: np.ndarray  # (N,)

    def subset(self, count: int) -> _Windows:
        if len(self.starts) <= count:
            return self
        pick = np.linspace(0, len(self.starts) - 1, count).round().astype(int)
        return dataclasses.replace(self, starts=self.starts[pick])


def _windows(
    angles: np.ndarray, volts: np.ndarray, episode_ids: np.ndarray, options: IdentificationOptions
) -> _Windows:
    # Commands before a window's first sample that a delay of up to this many periods brings in.
    history = options.longest_delay_steps
    horizon = options.horizon_steps
    guess = np.zeros_like(angles)
    starts: list[np.ndarray] = []
    boundaries = np.flatnonzero(np.diff(episode_ids) != 0) + 1
    for lo, hi in zip(np.r_[0, boundaries], np.r_[boundaries, len(episode_ids)]):
        if hi - lo >= 3:
            guess[lo:hi] = np.gradient(np.unwrap(angles[lo:hi], axis=0), axis=0)
        first, last = lo + history, hi - 1 - horizon
        if last >= first:
            starts.append(np.arange(first, last + 1, options.window_stride))
    start_array = np.concatenate(starts) if starts else np.zeros(0, dtype=int)
    return _Windows(start_array, angles, volts, guess, episode_ids)


class _Model:
    """Residual of one (start profile, delay) fit; x = [log factors, log F_c, log dead zone, θ̇₀ (W), α̇₀ (W)]."""

    def __init__(self, start: QubeParameters, delay_substeps: int, windows: _Windows, options: IdentificationOptions,
                 sample_time_s: float, counts_per_rev: int) -> None:  # fmt: skip
        self.start = start
        self.delay_substeps = delay_substeps
        self.w = windows
        self.options = options
        self.dt = sample_time_s / options.substeps
        self.counts_per_rad = counts_per_rev / (2.0 * math.pi)
        self.n_global = len(FITTED_PARAMETERS) + 2
        # Command in effect at each sub-step of each window: issued at sample s, it acts from
        # s·substeps + delay on; so sub-step m after the window start sees the command of sample
        # start + floor((m − delay) / substeps).
        m = np.arange(options.horizon_steps * options.substeps)
        offsets = np.floor_divide(m - delay_substeps, options.substeps)
        self.command_index = windows.starts[None, :] + offsets[:, None]  # (H·substeps, W)
        if (
            self.command_index.min() < 0
            or (windows.episode_ids[self.command_index] != windows.episode_ids[windows.starts][None, :]).any()
        ):
            raise ValueError(f"a delay of {delay_substeps} sub-steps reaches before a window's episode")

    def params(self, x: np.ndarray) -> QubeParameters:
        values = {name: getattr(self.start, name) * math.exp(float(v)) for name, v in zip(FITTED_PARAMETERS, x)}
        return replace(self.start, name="identified", **values)

    def actuator(self, x: np.ndarray) -> tuple[float, float]:
        k = len(FITTED_PARAMETERS)
        return math.exp(float(x[k])), math.exp(float(x[k + 1]))

    def x0(self) -> np.ndarray:
        starts = self.w.starts
        return np.concatenate(
            [
                np.zeros(len(FITTED_PARAMETERS)),
                [math.log(FRICTION_START_NM), math.log(DEAD_ZONE_START_V)],
                self.w.velocity_guess[starts, 0] / (self.dt * self.options.substeps),
                self.w.velocity_guess[starts, 1] / (self.dt * self.options.substeps),
            ]
        )

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        count = len(self.w.starts)
        factors = np.array([LOG_FACTOR_BOUNDS[name] for name in FITTED_PARAMETERS])
        low = np.concatenate(
            [-factors, np.log([FRICTION_BOUNDS_NM[0], DEAD_ZONE_BOUNDS_V[0]]), np.full(2 * count, -np.inf)]
        )
        high = np.concatenate(
            [factors, np.log([FRICTION_BOUNDS_NM[1], DEAD_ZONE_BOUNDS_V[1]]), np.full(2 * count, np.inf)]
        )
        return low, high

    def simulate(self, xs: np.ndarray) -> np.ndarray:
        """Residuals (P, 2·H·W) of P candidate vectors ``xs`` (P, n), all simulated as one batch.

        Row order within a candidate: for each predicted step, θ of every window, then α.
        """
        candidates, count = len(xs), len(self.w.starts)
        per = [self.params(x).constants() for x in xs]
        k = type(per[0])(*(np.repeat([getattr(c, f) for c in per], count) for f in per[0]._fields))
        actuators = np.array([self.actuator(x) for x in xs])
        friction_nm = np.repeat(actuators[:, 0], count)
        dead_zone_v = np.repeat(actuators[:, 1], count)
        starts = np.tile(self.w.starts, candidates)
        theta = self.w.angles[starts, 0].copy()
        alpha = self.w.angles[starts, 1].copy()
        theta_dot = xs[:, self.n_global : self.n_global + count].reshape(-1).copy()
        alpha_dot = xs[:, self.n_global + count :].reshape(-1).copy()
        volts = dead_zone(self.w.volts[np.tile(self.command_index, (1, candidates))], dead_zone_v)
        out = []
        substep = 0
        for step in range(1, self.options.horizon_steps + 1):
            for _ in range(self.options.substeps):
                applied = volts[substep] - coulomb_friction_volts(theta_dot, friction_nm, k.torque_per_volt)
                theta, alpha, theta_dot, alpha_dot = rk4_step(
                    theta, alpha, theta_dot, alpha_dot, applied, self.dt, k, np.sin, np.cos
                )
                substep += 1
            logged = self.w.angles[starts + step]
            out.append(((theta - logged[:, 0]) * self.counts_per_rad).reshape(candidates, count))
            out.append((np.angle(np.exp(1j * (alpha - logged[:, 1]))) * self.counts_per_rad).reshape(candidates, count))
        residual = np.concatenate(out, axis=1)
        # A diverging candidate (far-off parameters) gives inf/NaN: a large finite cost instead.
        return np.nan_to_num(residual, nan=1e6, posinf=1e6, neginf=-1e6)

    def residual(self, x: np.ndarray) -> np.ndarray:
        return self.simulate(x[None, :])[0]

    def jacobian(self, x: np.ndarray) -> csr_matrix:
        """Forward differences, every perturbation in one batch: each global parameter alone, then
        every window's θ̇₀ together and every α̇₀ together (a window's residual sees only its own)."""
        count, n_global = len(self.w.starts), self.n_global
        steps = FD_STEP * np.maximum(1.0, np.abs(x))
        xs = np.repeat(x[None, :], n_global + 3, axis=0)
        xs[1 + np.arange(n_global), np.arange(n_global)] += steps[:n_global]
        xs[n_global + 1, n_global : n_global + count] += steps[n_global : n_global + count]
        xs[n_global + 2, n_global + count :] += steps[n_global + count :]
        residuals = self.simulate(xs)
        base = residuals[0]
        dense = (residuals[1 : n_global + 1] - base).T / steps[:n_global]  # (R, n_global)
        rows = np.arange(len(base))
        window = rows % count
        d_theta = (residuals[n_global + 1] - base) / steps[n_global + window]
        d_alpha = (residuals[n_global + 2] - base) / steps[n_global + count + window]
        shape = (len(base), len(x))
        velocity = coo_matrix(
            (np.r_[d_theta, d_alpha], (np.r_[rows, rows], np.r_[n_global + window, n_global + count + window])),
            shape=shape,
        )
        global_part = coo_matrix(
            (dense.ravel(), (np.repeat(rows, n_global), np.tile(np.arange(n_global), len(rows)))), shape=shape
        )
        return (global_part + velocity).tocsr()

    def global_log_std(self, x: np.ndarray) -> np.ndarray:
        """Standard errors of the global unknowns at the fit ``x`` (the log-factors, log F_c, log dead
        zone; natural-log units, so σ = 0.05 is about ±5 %): Gauss–Newton, s² (JᵀJ)⁻¹ with s² the
        residual variance, its global block (the per-window velocities marginalized, not held).

        The residuals of one window are correlated (one window's prediction errors grow together over
        its horizon), so the windows, not the residuals, are the independent samples: the variance is
        scaled by the residuals per window (2 angles × ``horizon_steps``). On logs of boards built on
        a profile's masses that put the true values within 1–2 σ of the fit; on a rig whose masses
        differ, σ is that of the fitted set (its values absorb the unfitted mass), not of each
        physical value."""
        jac = self.jacobian(x)
        residual = self.residual(x)
        normal = (jac.T @ jac).toarray()
        n_global = self.n_global
        dof = max(1, len(residual) - len(x))
        variance = float(residual @ residual) / dof * 2 * self.options.horizon_steps
        # The global block of the inverse: solve for its columns only (lstsq: a direction the logs do
        # not excite is singular, and its σ then comes out large rather than a crash).
        columns = np.linalg.lstsq(normal, np.eye(len(x))[:, :n_global], rcond=None)[0][:n_global]
        return np.sqrt(np.maximum(np.diag(columns), 0.0) * variance)

    def fit(self, x0: np.ndarray | None, max_evaluations: int) -> tuple[np.ndarray, float, int]:
        low, high = self.bounds()
        start = self.x0() if x0 is None else x0
        start = np.clip(start, low + 1e-9, high - 1e-9)
        result = least_squares(
            self.residual,
            start,
            jac=self.jacobian,
            bounds=(low, high),
            tr_solver="lsmr",
            max_nfev=max_evaluations,
        )
        rms = float(np.sqrt(np.mean(result.fun**2)))
        return result.x, rms, int(result.nfev)


def identify(
    states: np.ndarray,
    command_v: np.ndarray,
    episode_ids: np.ndarray,
    sample_time_s: float,
    options: IdentificationOptions | None = None,
    counts_per_rev: int = 2048,
) -> Identification:
    """Fit plant, friction, dead zone and delay to logged samples (module docstring).

    ``states`` (N, ≥2) holds [θ, α, …] of consecutive samples [rad] (only the angles are used);
    ``command_v`` (N,) the voltage commanded at each sample [V]; ``episode_ids`` (N,) marks runs of
    consecutive samples (a window never crosses from one to the next). A
    :class:`rl_hil.data.transitions.TransitionDataset` provides all three.

    Raises :class:`IdentificationError` for non-finite or mismatched arrays and for logs with no
    window of ``horizon_steps`` + the longest delay consecutive samples.
    """
    options = options or IdentificationOptions()
    started = time.perf_counter()
    angles, volts, episodes = _checked_logs(states, command_v, episode_ids, sample_time_s)
    windows = _windows(angles, volts, episodes, options)
    need = options.horizon_steps + options.longest_delay_steps + 1
    if len(windows.starts) < MIN_WINDOWS:
        raise IdentificationError(
            f"only {len(windows.starts)} windows of {need} consecutive samples in {len(volts)} samples: "
            f"log longer runs (at least {MIN_WINDOWS} windows, one every {options.window_stride} samples)"
        )
    fits = _Fits(options, float(sample_time_s), counts_per_rev)
    start, delay, x_best = fits.screen(windows)
    if options.refine_delay:
        delay, x_best = fits.refine_delay(windows, start, delay, x_best)
    # 3. The final fit at that delay on up to max_windows windows.
    final = windows.subset(options.max_windows)
    rms, x, fit = fits.run(start, delay, final, x_best, options.max_evaluations)
    friction_nm, dead_zone_v = fit.actuator(x)
    log_std = dict(
        zip((*FITTED_PARAMETERS, "coulomb_friction_nm", "dead_zone_v"), map(float, fit.global_log_std(x)), strict=True)
    )
    covered = np.unique((final.starts[:, None] + np.arange(options.horizon_steps + 1)[None, :]).ravel())
    return Identification(
        params=fit.params(x),
        start_profile=start,
        coulomb_friction_nm=friction_nm,
        dead_zone_v=dead_zone_v,
        transport_delay_s=delay * float(sample_time_s) / options.substeps,
        rms_counts=rms,
        windows=len(final.starts),
        samples=int(len(covered)),
        wall_s=time.perf_counter() - started,
        candidates=tuple(fits.candidates),
        log_std=log_std,
    )


def _checked_logs(
    states: np.ndarray, command_v: np.ndarray, episode_ids: np.ndarray, sample_time_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(angles (N, 2) [θ, α] rad, commands (N,) V, episode ids (N,)) of :func:`identify`'s arguments,
    refused with IdentificationError when they do not fit together or are not finite."""
    states = np.asarray(states, dtype=np.float64)
    volts = np.asarray(command_v, dtype=np.float64).reshape(-1)
    episodes = np.asarray(episode_ids).reshape(-1)
    if states.ndim != 2 or states.shape[1] < 2:
        raise IdentificationError(f"states must be (N, >=2) [θ, α, …], got shape {states.shape}")
    if not (len(states) == len(volts) == len(episodes)):
        raise IdentificationError(
            f"states, command_v and episode_ids need one row per sample, got {len(states)}, {len(volts)}, {len(episodes)}"
        )
    if not (np.all(np.isfinite(states[:, :2])) and np.all(np.isfinite(volts))):
        raise IdentificationError("states and command_v must be finite")
    if not (isinstance(sample_time_s, (int, float)) and math.isfinite(sample_time_s) and sample_time_s > 0):
        raise IdentificationError(f"sample_time_s must be a positive time, got {sample_time_s!r}")
    return states[:, :2], volts, episodes


class _Fits:
    """The fits of one identification, each recorded as a :class:`Candidate`."""

    def __init__(self, options: IdentificationOptions, sample_time_s: float, counts_per_rev: int) -> None:
        self.options, self.sample_time_s, self.counts_per_rev = options, sample_time_s, counts_per_rev
        self.candidates: list[Candidate] = []

    def run(
        self, start: str, delay_substeps: int, subset: _Windows, x_global: np.ndarray | None, evaluations: int
    ) -> tuple[float, np.ndarray, _Model]:
        """(rms residual, fitted vector, model) of one fit from profile ``start`` at a delay, the global
        parameters started from ``x_global`` if given."""
        fit = _Model(profile(start), delay_substeps, subset, self.options, self.sample_time_s, self.counts_per_rev)
        x0 = fit.x0()
        if x_global is not None:
            n_global = len(FITTED_PARAMETERS) + 2
            x0[:n_global] = x_global[:n_global]
        x, rms, used = fit.fit(x0, evaluations)
        self.candidates.append(Candidate(start, delay_substeps, len(subset.starts), rms, used))
        return rms, x, fit

    def screen(self, windows: _Windows) -> tuple[str, int, np.ndarray]:
        """1. Every start profile at every whole-period delay: (best profile, its delay in sub-steps, its fit)."""
        options = self.options
        screening = windows.subset(options.screening_windows)
        screened = [
            (
                self.run(start, delay * options.substeps, screening, None, options.screening_evaluations)[:2],
                start,
                delay,
            )
            for start in options.start_profiles
            for delay in options.delay_steps
        ]
        (_, x_best), start, delay_steps = min(screened, key=lambda item: item[0][0])
        return start, delay_steps * options.substeps, x_best

    def refine_delay(self, windows: _Windows, start: str, delay: int, x_best: np.ndarray) -> tuple[int, np.ndarray]:
        """2. Climb sub-step by sub-step from the screened delay while the residual falls (within one
        period): (the delay in sub-steps, its fit)."""
        options = self.options
        search = windows.subset(options.search_windows)
        low, high = max(0, delay - options.substeps + 1), delay + options.substeps - 1
        tried: dict[int, tuple[float, np.ndarray]] = {}

        def score(d: int) -> float:
            if d not in tried:
                tried[d] = self.run(start, d, search, x_best, options.screening_evaluations)[:2]
            return tried[d][0]

        score(delay)
        while True:
            neighbours = [d for d in (delay - 1, delay + 1) if low <= d <= high]
            step = min(neighbours, key=score) if neighbours else None
            if step is None or score(step) >= score(delay):
                break
            delay = step
        return delay, tried[delay][1]


def identify_dataset(dataset: Any, options: IdentificationOptions | None = None) -> Identification:
    """:func:`identify` on a :class:`rl_hil.data.transitions.TransitionDataset` (its states, commands, episodes)."""
    if len(dataset) == 0:
        raise IdentificationError("the dataset holds no transitions")
    return identify(dataset.states, dataset.command_v, dataset.episode_ids, dataset.sample_time_s, options)


def format_identification(result: Identification) -> str:
    """A table: fitted vs start-profile values, actuator, delay, residual."""
    start = profile(result.start_profile)
    lines = [
        f"identified from {result.samples} samples ({result.windows} windows), start profile {result.start_profile!r}, "
        f"residual {result.rms_counts:.2f} counts rms, {result.wall_s:.0f} s",
        f"{'parameter':24s} {'fitted':>12s} {result.start_profile:>12s}",
    ]
    for name in FITTED_PARAMETERS:
        lines.append(f"{name:24s} {getattr(result.params, name):12.5g} {getattr(start, name):12.5g}")
    lines.append(f"{'coulomb_friction_nm':24s} {result.coulomb_friction_nm:12.5g}")
    lines.append(f"{'dead_zone_v':24s} {result.dead_zone_v:12.5g}")
    lines.append(f"{'transport_delay_s':24s} {result.transport_delay_s:12.5g}")
    return "\n".join(lines)
