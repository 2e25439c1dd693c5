"""Swing-up experiments of section 4.4: configuration, one closed-loop run, success judgement,
and the files each run writes.

Settings:
  realistic (default)  controller model RK4 at dt, plant = true physics (RK4 substeps)
  paper                controller model forward Euler at dt (eq. 2.1), plant = that Euler model
  ``controller_integrator`` may override the model (e.g. Euler against the true physics).
Success: over the last 0.5 s both wrapped joint errors to upright < 0.1 rad and both joint
speeds < 0.5 rad/s.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass, fields
from enum import Enum
from pathlib import Path

import numpy as np

from .estimation import BASE_NAMES, EstimationOptions, OnlineEstimator, base_parameters
from .io import ensure_dir, write_csv, write_json, write_npz
from .model import check_dt, load_model
from .mpc import ClosedLoopRun, MPCOptions, NonFiniteStateError, RecedingHorizonController, run_closed_loop
from .plant import Plant, PlantConfig, PlantKind
from .problem import Problem
from .types import (X_HANGING, X_UPRIGHT, Backend, Bounds, CostWeights, InputMode, Integrator, PhysicalParams,
                    Robot, SolverOptions)

DEFAULTS_FILE = Path(__file__).resolve().parent / "defaults.toml"
SUCCESS_WINDOW_S = 0.5
SUCCESS_Q_TOL = 0.1  # rad
SUCCESS_QD_TOL = 0.5  # rad/s
METHOD_LABELS = {InputMode.NONE: "no constraints", InputMode.CLAMP: "naive clamping",
                 InputMode.SQUASH: "squashing", InputMode.BOXQP: "box-QP"}


class ConfigError(ValueError):
    """A configuration file or value is malformed."""


class Setting(str, Enum):
    REALISTIC = "realistic"
    PAPER = "paper"


@dataclass(frozen=True)
class SwingupConfig:
    robot: Robot
    method: InputMode
    weights: CostWeights
    u_max: float
    setting: Setting = Setting.REALISTIC
    controller_integrator: Integrator | None = None  # None: from the setting
    horizon: int = 300
    dt: float = 0.01
    duration: float = 5.0
    first_iterations: int = 200
    step_iterations: int = 5
    second_order: bool = True
    terminal_slide: bool = False
    substeps: int = 10
    controller_params: PhysicalParams = PhysicalParams()
    plant_params: PhysicalParams = PhysicalParams()
    backend: Backend = Backend.COMPILED
    estimation: EstimationOptions | None = None  # None: plan from the raw measurement, nominal model
    time_budget_s: float | None = None  # per-solve (per-step) time budget, s; None: iteration caps only
    delay_compensation_steps: int = 0  # actuation delay the controller knows of and compensates (periods)
    hold_P: tuple | None = None  # hold-mode stage weight diagonal (mpc.MPCOptions); None: no hold mode
    hold_enter: tuple = (0.2, 1.0)
    hold_exit: tuple = (0.4, 2.0)

    def __post_init__(self):
        try:
            object.__setattr__(self, "backend", Backend(self.backend))
        except ValueError:
            raise ConfigError(f"unknown backend {self.backend!r}; choose from compiled, python") from None
        try:
            object.__setattr__(self, "robot", Robot(self.robot))
        except ValueError:
            raise ConfigError(f"unknown robot {self.robot!r}; choose from {[r.value for r in Robot]}") from None
        try:
            object.__setattr__(self, "method", InputMode(self.method))
        except ValueError:
            raise ConfigError(f"unknown method {self.method!r}; choose from {[m.value for m in InputMode]}") from None
        try:
            object.__setattr__(self, "setting", Setting(self.setting))
        except ValueError:
            raise ConfigError(f"unknown setting {self.setting!r}; choose from realistic, paper") from None
        if self.controller_integrator is not None:
            try:
                object.__setattr__(self, "controller_integrator", Integrator(self.controller_integrator))
            except ValueError:
                raise ConfigError(f"unknown model {self.controller_integrator!r}; choose from euler, rk4") from None
        if not (isinstance(self.u_max, (int, float)) and math.isfinite(self.u_max) and self.u_max > 0):
            raise ConfigError(f"u_max must be a positive number of N m, got {self.u_max!r}")
        if not isinstance(self.horizon, int) or isinstance(self.horizon, bool) or self.horizon < 1:
            raise ConfigError(f"horizon must be a positive integer number of knots, got {self.horizon!r}")
        try:
            check_dt(self.dt)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        if not (isinstance(self.duration, (int, float)) and self.duration > 0 and math.isfinite(self.duration)):
            raise ConfigError(f"duration must be a positive number of seconds, got {self.duration!r}")
        for name in ("first_iterations", "step_iterations", "substeps"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ConfigError(f"{name} must be an integer >= 1, got {v!r}")
        if self.time_budget_s is not None and not (isinstance(self.time_budget_s, (int, float))
                                                   and not isinstance(self.time_budget_s, bool)
                                                   and math.isfinite(self.time_budget_s) and self.time_budget_s > 0):
            raise ConfigError(f"time_budget_s must be a positive number of seconds or None, got {self.time_budget_s!r}")
        try:
            MPCOptions(hold_P=self.hold_P, hold_enter=self.hold_enter, hold_exit=self.hold_exit,
                       terminal_slide=self.terminal_slide, delay_steps=self.delay_compensation_steps)
        except (TypeError, ValueError) as exc:
            raise ConfigError(str(exc)) from None
        if self.estimation is not None and not isinstance(self.estimation, EstimationOptions):
            raise ConfigError(f"estimation must be an EstimationOptions or None, got {type(self.estimation).__name__}")
        if self.weights.nu != self.robot.nu:
            raise ConfigError(f"R must be {self.robot.nu}x{self.robot.nu} for the {self.robot.value}")

    @property
    def integrator(self) -> Integrator:
        if self.controller_integrator is not None:
            return self.controller_integrator
        return Integrator.RK4 if self.setting is Setting.REALISTIC else Integrator.EULER

    @property
    def plant_kind(self) -> PlantKind:
        return PlantKind.TRUE if self.setting is Setting.REALISTIC else PlantKind.EULER

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.dt))

    @property
    def bounds(self) -> Bounds:
        return Bounds.symmetric(self.u_max, self.robot.nu)


# -- configuration files ---------------------------------------------------------------------
_ROBOT_KEYS = {"u_max", "P", "R", "P_N", "hold_P"}
_RUN_KEYS = {"horizon", "dt", "duration", "first_iterations", "step_iterations", "second_order", "terminal_slide",
             "hold_enter", "hold_exit"}
_PLANT_KEYS = {"substeps"}
_ESTIMATION_KEYS = {"enabled"} | {f.name for f in fields(EstimationOptions)}


def load_config(path: Path | None = None) -> dict:
    """Defaults merged with ``path`` (TOML), table by table. Raises ConfigError."""
    cfg = tomllib.loads(DEFAULTS_FILE.read_text())
    if path is not None:
        try:
            user = tomllib.loads(Path(path).read_text())
        except FileNotFoundError:
            raise ConfigError(f"config file {path} not found") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"malformed TOML in {path}: {exc}") from None
        for table, values in user.items():
            allowed = {"pendubot": _ROBOT_KEYS, "acrobot": _ROBOT_KEYS, "run": _RUN_KEYS, "plant": _PLANT_KEYS,
                       "estimation": _ESTIMATION_KEYS}
            if table not in allowed:
                raise ConfigError(f"{path}: unknown table [{table}]; expected one of {sorted(allowed)}")
            if not isinstance(values, dict):
                raise ConfigError(f"{path}: {table} must be a table ([{table}]), got the value {values!r}")
            unknown = set(values) - allowed[table]
            if unknown:
                raise ConfigError(f"{path}: unknown key(s) {sorted(unknown)} in [{table}]")
            cfg[table].update(values)
    return cfg


def weights_from(table: dict, robot: Robot) -> CostWeights:
    try:
        return CostWeights.diagonal(table["P"], table["R"], table["P_N"])
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"[{robot.value}] weights: {exc}") from None


def make_config(robot, method, cfg: dict | None = None, **overrides) -> SwingupConfig:
    """A SwingupConfig from a loaded config dict (defaults if None) and keyword overrides
    (SwingupConfig fields; None values are ignored). Two switches are not fields:
    ``estimation_enabled`` (default: [estimation] enabled) and ``hold`` (default True: the robot
    table's hold_P, if any). The paper setting reproduces the paper's controller: no estimation
    and no hold mode unless ``estimation`` / ``hold_P`` are given explicitly."""
    cfg = cfg or load_config()
    overrides = dict(overrides)
    estimation_enabled = overrides.pop("estimation_enabled", None)
    hold = overrides.pop("hold", None)
    try:
        robot = Robot(robot)
    except ValueError:
        raise ConfigError(f"unknown robot {robot!r}; choose from pendubot, acrobot") from None
    if robot is Robot.FULL:
        raise ConfigError("swing-up experiments are defined for the pendubot and the acrobot")
    rt = cfg[robot.value]
    run = cfg["run"]
    kw = dict(robot=robot, method=method, weights=weights_from(rt, robot), u_max=rt["u_max"],
              horizon=run["horizon"], dt=run["dt"], duration=run["duration"],
              first_iterations=run["first_iterations"], step_iterations=run["step_iterations"],
              second_order=run["second_order"], terminal_slide=run["terminal_slide"],
              substeps=cfg["plant"]["substeps"])
    try:
        realistic = Setting(overrides.get("setting") or Setting.REALISTIC) is Setting.REALISTIC
    except ValueError:
        raise ConfigError(f"unknown setting {overrides.get('setting')!r}; choose from realistic, paper") from None
    est = dict(cfg.get("estimation", {}))
    enabled = est.pop("enabled", False) if estimation_enabled is None else estimation_enabled
    if enabled and realistic:
        try:
            kw["estimation"] = EstimationOptions(**est)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"[estimation]: {exc}") from None
    if (hold is None or hold) and realistic and rt.get("hold_P"):
        kw["hold_P"] = tuple(rt["hold_P"])
    for key in ("hold_enter", "hold_exit"):
        if key in run:
            kw[key] = tuple(run[key])
    kw.update({k: v for k, v in overrides.items() if v is not None})
    return SwingupConfig(**kw)


# -- judging a run ---------------------------------------------------------------------------
def wrapped_error(X: np.ndarray) -> np.ndarray:
    """(S, 2) joint errors to upright, wrapped into [-pi, pi)."""
    return (X[:, :2] - X_UPRIGHT[:2] + math.pi) % (2 * math.pi) - math.pi


def in_goal_set(X: np.ndarray) -> np.ndarray:
    return (np.abs(wrapped_error(X)) < SUCCESS_Q_TOL).all(axis=1) & (np.abs(X[:, 2:]) < SUCCESS_QD_TOL).all(axis=1)


def judge(t: np.ndarray, X: np.ndarray) -> dict:
    """Success, time after which the state stays in the goal set, final errors."""
    inside = in_goal_set(X)
    window = t >= t[-1] - SUCCESS_WINDOW_S - 1e-9
    success = bool(inside[window].all())
    outside = np.flatnonzero(~inside)
    if outside.size == 0:
        t_up = float(t[0])
    elif outside[-1] == len(t) - 1:
        t_up = None
    else:
        t_up = float(t[outside[-1] + 1])
    e = wrapped_error(X[-1:])[0]
    return {"success": success, "t_upright": t_up, "final_q_error": np.abs(e).tolist(),
            "final_qd_error": np.abs(X[-1, 2:]).tolist()}


def percentiles_ms(times_s) -> dict:
    a = np.asarray(times_s) * 1e3
    if a.size == 0:
        return {k: None for k in ("mean", "p50", "p95", "p99", "max")}
    return {"mean": float(a.mean()), "p50": float(np.percentile(a, 50)), "p95": float(np.percentile(a, 95)),
            "p99": float(np.percentile(a, 99)), "max": float(a.max())}


@dataclass(frozen=True)
class SwingupResult:
    config: SwingupConfig
    run: ClosedLoopRun
    summary: dict
    U_full: np.ndarray  # (S+1, 2) joint torques per row, last row NaN
    error: str | None = None  # set when the run stopped early (non-finite measured state)


def run_swingup(config: SwingupConfig, progress: bool = False, generated_dir=None, faults=None) -> SwingupResult:
    """One closed-loop swing-up. ``faults`` (a ddp_runtime.faults realization: plant_params,
    measure, disturbance, delay_steps, describe()) injects mismatch, noise, disturbances, delay.
    A non-finite measured state ends the run early: the result then carries ``error`` and the
    trajectory so far (the summary says success = False)."""
    model = load_model(config.robot, config.integrator, config.controller_params, config.dt, generated_dir)
    # mode "none" ignores the limit entirely (the paper's unconstrained case): unbounded problem;
    # its summary still counts the steps beyond the robot's limit as bound_violations
    bounds = Bounds.unbounded(config.robot.nu) if config.method is InputMode.NONE else config.bounds
    problem = Problem(model, X_HANGING, config.horizon, config.weights, bounds)
    sopt = SolverOptions(input_mode=config.method, second_order=config.second_order, backend=config.backend,
                         time_budget_s=config.time_budget_s)
    mopt = MPCOptions(first_iterations=config.first_iterations, step_iterations=config.step_iterations,
                      terminal_slide=config.terminal_slide, hold_P=config.hold_P, hold_enter=config.hold_enter,
                      hold_exit=config.hold_exit, delay_steps=config.delay_compensation_steps)
    estimator = None
    if config.estimation is not None and config.estimation.active:
        estimator = OnlineEstimator(model, config.controller_params, config.dt, config.estimation)
    controller = RecedingHorizonController(problem, sopt, mopt, estimator=estimator)
    plant_params = config.plant_params if faults is None else faults.plant_params
    plant = Plant(PlantConfig(kind=config.plant_kind, substeps=config.substeps, params=plant_params),
                  generated_dir)
    hooks = {} if faults is None else dict(measure=faults.measure, disturbance=faults.disturbance,
                                           delay_steps=faults.delay_steps)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=config.steps, desc=f"{config.robot.value} {config.method.value} {config.setting.value}",
                   unit="step", leave=False)
    error = None
    try:
        run = run_closed_loop(controller, plant, X_HANGING, config.steps, config.dt,
                              (lambda s: bar.update(1)) if bar is not None else None, **hooks)
    except NonFiniteStateError as exc:
        run, error = exc.run, str(exc)
    finally:
        if bar is not None:
            bar.close()
    U_full = np.full((len(run.t), 2), np.nan)
    U_full[:-1] = run.U @ config.robot.actuation.T
    summary = summarize(config, run)
    if error is not None:
        summary["success"] = False
        summary["error"] = error
    if faults is not None:
        summary["faults"] = faults.describe()
    summary["hold_steps"] = int(sum(r.holding for r in run.steps))
    summary["estimation"] = _estimation_summary(config, estimator)
    return SwingupResult(config, run, summary, U_full, error)


def _estimation_summary(config: SwingupConfig, estimator: OnlineEstimator | None) -> dict:
    """What the online estimation did in one run (for summary.json)."""
    if estimator is None:
        return {"enabled": False}
    out = {"enabled": True, "options": asdict(config.estimation), "base_parameter_names": list(BASE_NAMES),
           "theta_nominal": base_parameters(config.controller_params).tolist(), "model_updates": 0}
    idf = estimator.identifier
    if idf is not None:
        out.update(theta_final=idf.theta().tolist(), theta_relative_std=idf.relative_std(),
                   model_updates=len(estimator.updates), unrealisable_estimates=idf.rejected)
    if estimator.filter is not None:
        out["filter_inflations"] = estimator.filter.inflations
    return out


def summarize(config: SwingupConfig, run: ClosedLoopRun) -> dict:
    b = config.bounds
    constrained = config.method is not InputMode.NONE
    violations = int(((run.U < b.u_min) | (run.U > b.u_max)).any(axis=1).sum()) if len(run.U) else 0
    step_times = [r.solve_s for r in run.steps[1:]]
    iters = np.array([r.iterations for r in run.steps[1:]]) if len(run.steps) > 1 else np.zeros(1)
    out = {"robot": config.robot.value, "method": config.method.value, "setting": config.setting.value,
           "controller_model": config.integrator.value, "plant": config.plant_kind.value}
    out.update(judge(run.t, run.X))
    out.update({
        "max_abs_u": float(np.abs(run.U).max()) if len(run.U) else 0.0,
        "bound_violations": violations,
        "constrained": constrained,
        "steps": len(run.steps),
        "sim_s": float(run.t[-1]),
        "wall_s": float(run.wall_s),
        "realtime_factor": float(run.t[-1] / run.wall_s) if run.wall_s > 0 else None,
        "first_solve_s": float(run.steps[0].solve_s) if run.steps else None,
        "first_solve_iterations": int(run.first_solve.iterations) if run.first_solve else 0,
        "first_solve_stop": run.first_solve.stop_reason.value if run.first_solve and not run.steps[0].fallback
        else "failed",
        "fallbacks": int(sum(r.fallback for r in run.steps)),
        "nonfinite_controls": int(sum(r.nonfinite for r in run.steps)),
        "step_ms": percentiles_ms(step_times),
        "iterations_per_step": {"mean": float(iters.mean()), "max": int(iters.max())},
        "weights": {"P": np.diag(config.weights.P).tolist(), "R": np.diag(config.weights.R).tolist(),
                    "P_N": np.diag(config.weights.P_N).tolist()},
        "u_max": config.u_max, "horizon": config.horizon, "dt": config.dt, "duration": config.duration,
        "first_iterations": config.first_iterations, "step_iterations": config.step_iterations,
        "second_order": config.second_order, "backend": config.backend.value,
    })
    return out


def run_curves(result: SwingupResult, plotting):
    """plotting.RunCurves of a result, bounds drawn on the actuated joint (none for mode none)."""
    cfg = result.config
    lo, hi = np.full(2, -np.inf), np.full(2, np.inf)
    if cfg.method is not InputMode.NONE:
        act = np.flatnonzero(cfg.robot.actuation.any(axis=1))
        lo[act], hi[act] = cfg.bounds.u_min, cfg.bounds.u_max
    return plotting.RunCurves(METHOD_LABELS[cfg.method], result.run.t, result.run.X, result.U_full, lo, hi,
                              result.summary["success"])


def save_run(result: SwingupResult, out_dir, figures: bool = True) -> Path:
    """summary.json, trajectory.npz/.csv (t, q1, q2, qd1, qd2, u1, u2; one row per control step,
    the last row's controls NaN), and (figures=True) figure.png, frames.png, arm.gif."""
    out = ensure_dir(out_dir)
    run = result.run
    rows = np.column_stack([run.t, run.X, result.U_full])
    write_npz(out / "trajectory.npz", t=run.t, X=run.X, U=result.U_full,
              solve_s=np.array([r.solve_s for r in run.steps]),
              iterations=np.array([r.iterations for r in run.steps]))
    write_csv(out / "trajectory.csv", ["t", "q1", "q2", "qd1", "qd2", "u1", "u2"], rows)
    if figures:
        from . import plotting  # plotting stays out of the solver's import graph
        cfg = result.config
        curves = run_curves(result, plotting)
        title = f"{cfg.robot.value}, {METHOD_LABELS[cfg.method]}, {cfg.setting.value} setting"
        plotting.plot_mode_grid([curves], title, out / "figure.png")
        plotting.plot_frames_strip(run.t, run.X, out / "frames.png", title=title)
        plotting.save_arm_gif(run.t, run.X, out / "arm.gif", title=title)
    write_json(out / "summary.json", result.summary)
    return out
