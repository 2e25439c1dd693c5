"""The ICRA 2025 hardware stage of RealAIGym, simulated as its code runs it.

Read from double_pendulum (experiments/icra_2025/parameters.py, leaderboard_score_run.py;
src/python/double_pendulum/controller/global_policy_testing_controller.py
GlobalPolicyTestingControllerV2, controller/pid/point_pid_controller.py,
experiments/hardware_control_loop_tmotors.py run_experiment) and written here in our own terms
(docs/realaigym.md, "Simulated hardware stage (ICRA 2025)", lists every reading and choice):

  robot      design C.1 model 1.0 WITH its friction (b 0.001, Coulomb 0.16 / 0.12 N m smoothed by
             atan(100 qd)) and rotor inertia (Ir, gear 6); both motors take torque (limits 6, 6);
             the plant is params.py's, integrated by RK4 in ``substeps`` steps per call;
  loop       60 s; the controller called every ``dt`` (2 ms, the entry's rate; t = k dt, the
             hardware's wall clock with the period held) with the newest reading; its torque clipped to +-6 N m per joint; outside the resets the
             passive joint's torque limited to +-0.5 N m (the rule's friction compensation);
  resets     10 at linspace(60/11, 60 - 60/11, 10) + U(-1, 1) s; each drives the arm to a goal
             q ~ U(-pi, pi)^2 (at rest) with a PID on both joints (kp 2, ki 0, kd 0.3; the PID's
             dt 0.001 s although the loop runs at the controller's period; the position term
             clipped to +-3 N m; each joint to +-6; errors kept over all resets, never wrapped) plus
             gravity compensation -G(q); a reset lasts while its accumulated time is <= 1 s or any of
             the last 10 readings violated a limit; the controller is not called (and not told);
  limits     |q_i| > 3.5 pi or |qd_i| > 20 rad/s in a reading starts an extra reset at once
             (outside a reset): inserted into the schedule, every later reset moved back by the
             time since the previous reset's scheduled start (the first: by t);
  safety     |q_i| > 4 pi or |qd_i| > 25 rad/s in a new reading ends the run (the hardware damps
             the motors and stops); that reading is not saved, the rest of the 60 s scores nothing;
  sensing    the controller, the reset logic, the safety check and the score see the READING:
             the true state ``delay_s`` old (whole substeps; the initial state before), positions
             quantised to the motors' 25 / 65536 rad, Gaussian noise of ``vel_noise`` rad/s on the
             velocities (seeded); the values estimated from the published real-system runs
             (hw_estimate.py; docs/realaigym.md);
  score      as the benchmark scores a hardware run (analysis/leaderboard.py leaderboard_scores,
             score_version "v3", on the saved trajectory's time and MEASURED state): uptime = the
             sum of diff(T, prepend 0) over the rows with the end effector above 0.45 m; score =
             uptime / 60 s; also the number of swing-ups (rising edges 1 s apart).

Seeds: the reset schedule and goals from numpy default_rng(SeedSequence([seed, 8, 0])), the
velocity noise from ([seed, 8, 1]).
"""
from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from ..closed_loop import periods_overrun, timed_call, wait_until

from .params import DESIGN_C1_MODEL_1_0, ROBOTS, PendulumParams
from .plant import Plant
from .reset_pid import PIDGains, ResetState, reset_times

T_FINAL = 60.0  # s
N_RESETS = 10
RESET_LENGTH = 1.0  # s
KP, KI, KD = 2.0, 0.0, 0.3
PID_DT = 0.001  # s: the PID's own dt (the class default; leaderboard_score_run.py passes none)
P_LIMIT = 3.0  # N m: the PID's position contribution
TAU_LIMIT = 6.0  # N m per joint (run_experiment tau_limit)
PASSIVE_LIMIT = 0.5  # N m: the passive joint's friction compensation allowed by the rules
POS_LIMIT = 3.5 * math.pi  # rad: a forced reset
VEL_LIMIT = 20.0  # rad/s: a forced reset
SAFETY_POS = 4.0 * math.pi  # rad: the run stops
SAFETY_VEL = 25.0  # rad/s: the run stops
VIOLATION_WINDOW = 10  # readings without a violation before a reset may end
POS_QUANTUM = 25.0 / 65536.0  # rad: the motors' position encoding (seen in the recorded runs)
SEED_CODE = 8  # the hardware stage's stream in SeedSequence([seed, 8, ...]) (campaigns.TEST_CODE)

#: the velocity noise per robot (rad/s, both joints): the robust std of the recorded velocities about
#: their smooth fit in the slow phases of the published design C.1 runs (hw_estimate.py; mean of the
#: three ilqr_tvlqr_lqr runs per robot, docs/realaigym.md)
VEL_NOISE = {"pendubot": 0.10, "acrobot": 0.007}
#: the loop's lag from a command to its effect in the readings (s): the pendubot runs' estimate
#: (5.75-6.25 ms); the acrobot runs' estimate is ill-conditioned, the same value is used
DELAY_S = 0.006


def hardware_params() -> PendulumParams:
    """The ICRA 2025 robot: design C.1 model 1.0 with friction and rotor inertia, limits [6, 6]."""
    return DESIGN_C1_MODEL_1_0.with_(tl1=TAU_LIMIT, tl2=TAU_LIMIT)


@dataclass(frozen=True)
class HardwareOptions:
    """How the simulated hardware senses and steps (defaults: the estimates above)."""

    vel_noise: float | None = None  # rad/s on both velocities; None: VEL_NOISE[robot]
    delay_s: float = DELAY_S  # s, realised in whole substeps
    pos_quantum: float = POS_QUANTUM  # rad; 0: none
    dt: float = 0.002  # s between controller calls
    substeps: int = 4  # RK4 steps per call
    t_final: float = T_FINAL
    n_resets: int = N_RESETS

    def __post_init__(self):
        for name in ("delay_s", "pos_quantum"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v < 0:
                raise ValueError(f"{name} must be a number >= 0, got {v!r}")
        if self.vel_noise is not None and (not isinstance(self.vel_noise, (int, float)) or not math.isfinite(self.vel_noise)
                                           or self.vel_noise < 0):
            raise ValueError(f"vel_noise must be a number >= 0 (rad/s), got {self.vel_noise!r}")
        if not isinstance(self.dt, (int, float)) or not math.isfinite(self.dt) or self.dt <= 0:
            raise ValueError(f"dt must be a positive number of seconds, got {self.dt!r}")
        if not isinstance(self.substeps, int) or isinstance(self.substeps, bool) or self.substeps < 1:
            raise ValueError(f"substeps must be an integer >= 1, got {self.substeps!r}")
        if not isinstance(self.t_final, (int, float)) or not math.isfinite(self.t_final) or self.t_final <= 0:
            raise ValueError(f"t_final must be a positive number of seconds, got {self.t_final!r}")
        if not isinstance(self.n_resets, int) or isinstance(self.n_resets, bool) or self.n_resets < 0:
            raise ValueError(f"n_resets must be an integer >= 0, got {self.n_resets!r}")

    def noise_for(self, robot: str) -> float:
        return float(VEL_NOISE[robot] if self.vel_noise is None else self.vel_noise)

    def delay_substeps(self) -> int:
        return int(round(self.delay_s / (self.dt / self.substeps)))


def _violates(y, pos_limit: float, vel_limit: float) -> bool:
    return abs(y[0]) > pos_limit or abs(y[1]) > pos_limit or abs(y[2]) > vel_limit or abs(y[3]) > vel_limit


@dataclass
class HardwareResets(ResetState):
    """The reset schedule and its PID (GlobalPolicyTestingControllerV2 with the ICRA 2025 settings).
    ``control(t, y, inner)`` returns (u, in_reset): the PID plus gravity compensation during a
    reset, else the inner controller's ``control(t, y)``."""

    reset_times: list  # s, scheduled starts, the last one inf
    goals: list  # (q1, q2) per reset (10 n + 1 drawn, as the benchmark)
    params: PendulumParams
    reset_length: float = RESET_LENGTH
    log: list = field(default_factory=list)

    @classmethod
    def draw(cls, seed, params: PendulumParams, t_max: float = T_FINAL, n: int = N_RESETS) -> "HardwareResets":
        rng = np.random.default_rng(np.random.SeedSequence([int(s) for s in seed]))
        goals = rng.uniform(-math.pi, math.pi, (10 * n + 1, 2))
        times = reset_times(rng, t_max, n)  # (after the goals: the ICRA 2025 code's order of draws)
        return cls(times, [(float(a), float(b)) for a, b in goals], params)

    def __post_init__(self):
        self._start(PIDGains(KP, KI, KD, PID_DT, P_LIMIT), (TAU_LIMIT, TAU_LIMIT))
        self.violations: deque = deque(maxlen=VIOLATION_WINDOW)
        self.forced = 0
        self.goal = (0.0, 0.0)

    def pid(self, y) -> tuple[float, float]:
        """PID towards the goal (errors unwrapped, never cleared) plus gravity compensation."""
        u = self._reset_pid.torques(self.goal, y)
        G = self._plant.gravity(float(y[0]), float(y[1]))
        return u[0] - G[0], u[1] - G[1]

    def control(self, t: float, y, inner):
        violation = _violates(y, POS_LIMIT, VEL_LIMIT)
        self.violations.append(violation)
        if (violation or t >= self.reset_times[self.counter]) and not self.reset_mode:
            self.reset_mode = True
            self.goal = self.goals[self.counter]
            self.reset_timer = 0.0
            if violation:
                self.reset_times.insert(self.counter, t)
                shift = t if self.counter == 0 else t - self.reset_times[self.counter - 1]
                for i in range(self.counter + 1, len(self.reset_times)):
                    self.reset_times[i] += shift
                self.forced += 1
            self.log.append({"t_start": t, "goal": list(self.goal), "forced": violation,
                             "reading": [float(v) for v in y]})
            self.counter += 1
        if self.reset_mode and self.reset_timer > self.reset_length and not any(self.violations):
            self.reset_mode = False
            self.log[-1]["t_end"] = t
        if self.reset_mode:
            u = self.pid(y)
            self.reset_timer += t - self.last_t
            in_reset = True
        else:
            u = inner.control(t, np.array(y, dtype=float))
            in_reset = False
        self.last_t = t
        return u, in_reset


@dataclass
class HardwareEpisode:
    """The saved trajectory (rows k = 0..S-1: call time T, reading Y, applied torque U, true
    state X, in_reset), the reset log, why it ended, and the timing."""

    T: np.ndarray
    Y: np.ndarray
    U: np.ndarray
    X: np.ndarray
    in_reset: np.ndarray
    resets: list
    forced_resets: int
    safety_stop: dict | None
    error: str | None
    controller_s: float
    plant_s: float
    extra: dict = field(default_factory=dict)


def _two_torques(u, in_reset: bool) -> tuple[np.ndarray, bool]:
    """The wrapper's (u, in_reset) with u as two torques (N m); a control of another size raises."""
    return np.asarray(u, dtype=float).reshape(2), in_reset


def run_hardware_episode(controller, robot: str, seed: int = 0, options: HardwareOptions = HardwareOptions(),
                         x0=(0.0, 0.0, 0.0, 0.0), resets: HardwareResets | None = None) -> HardwareEpisode:
    """One simulated ICRA 2025 hardware run of ``controller`` (the benchmark protocol of
    simulate.BenchmarkController: reset(), control(t, x) -> (2,) torques). ``resets``: a schedule
    of one's own (tests), else the seed's draw."""
    if robot not in ROBOTS:
        raise ValueError(f"unknown robot {robot!r}; choose from {', '.join(ROBOTS)}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    o = options
    p = hardware_params()
    plant = Plant(p)
    passive = 1 if robot == "pendubot" else 0
    if resets is None:
        resets = HardwareResets.draw((seed, SEED_CODE, 0), p, o.t_final, o.n_resets)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), SEED_CODE, 1]))
    sigma = o.noise_for(robot)
    quantum = float(o.pos_quantum)
    nd = o.delay_substeps()
    h = o.dt / o.substeps
    x = tuple(float(v) for v in x0)
    past: deque = deque([x], maxlen=nd + 1)  # true states, one per substep; past[0] is nd substeps old
    T, Y, U, X, R = [], [], [], [], []
    t = 0.0
    k = 0
    safety = error = None
    ctrl_s = plant_s = 0.0
    controller.reset()
    # a paced controller (the entry's thread planner) runs in real time, as simulate.run_episode runs
    # it: the periods a call overran get no call (no row), the torque sent last held
    paced, clock0, u = bool(getattr(controller, "paced", False)), None, [0.0, 0.0]
    while t < o.t_final:
        if clock0 is not None:
            late = periods_overrun(clock0, k, o.dt)
            for _ in range(late):
                for _ in range(o.substeps):
                    x = plant.step(x, u, h)
                    past.append(x)
                k += 1
            t = k * o.dt
            if not all(math.isfinite(v) for v in x):
                error = f"non-finite state at t = {t:.3f} s"
                break
            if t >= o.t_final:
                break
            wait_until(clock0 + k * o.dt)
        xm = past[0]
        q1, q2 = xm[0], xm[1]
        if quantum > 0.0:
            q1, q2 = quantum * round(q1 / quantum), quantum * round(q2 / quantum)
        nz = rng.normal(0.0, sigma, 2) if sigma > 0.0 else (0.0, 0.0)
        y = (q1, q2, xm[2] + float(nz[0]), xm[3] + float(nz[1]))
        if k > 0 and _violates(y, SAFETY_POS, SAFETY_VEL):
            safety = {"t": t, "reading": list(y), "true_state": list(x)}
            break
        out, error, c0, c1 = timed_call(lambda: _two_torques(*resets.control(t, y, controller)))
        if error is not None:
            break
        u, in_reset = out
        ctrl_s += c1 - c0
        if paced and clock0 is None:  # the clock starts once the first plan exists
            clock0 = c1
        u = [min(max(float(u[0]), -TAU_LIMIT), TAU_LIMIT), min(max(float(u[1]), -TAU_LIMIT), TAU_LIMIT)]
        if not in_reset:
            u[passive] = min(max(u[passive], -PASSIVE_LIMIT), PASSIVE_LIMIT)
        T.append(t)
        Y.append(y)
        U.append(tuple(u))
        X.append(x)
        R.append(in_reset)
        for _ in range(o.substeps):
            x = plant.step(x, u, h)
            past.append(x)
        plant_s += time.perf_counter() - c1
        k += 1
        t = k * o.dt  # the loop holds its period (t is the wall clock there): no accumulated round-off
        if not all(math.isfinite(v) for v in x):
            error = f"non-finite state at t = {t:.3f} s"
            break
    extra = {"missed_periods": k - len(T)} if paced else {}
    if callable(getattr(controller, "close", None)):  # (the thread planner's worker)
        controller.close()
    if callable(getattr(controller, "timing", None)):
        extra["calls"] = controller.timing()
    return HardwareEpisode(np.array(T), np.array(Y).reshape(-1, 4), np.array(U).reshape(-1, 2),
                           np.array(X).reshape(-1, 4), np.array(R, dtype=bool), resets.log, resets.forced,
                           safety, error, ctrl_s, plant_s, extra)
