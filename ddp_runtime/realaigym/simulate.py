"""One benchmark episode: the controller protocol, the fault models and the simulation loop.

The loop follows double_pendulum's Simulator (src/python/double_pendulum/simulation/simulation.py,
simulate / controller_step / get_measurement / get_real_applied_u / step):

  t = 0; record (t, x0)
  while t < t_final:                       # t accumulates t += dt in floating point, as there
      x_meas = measurement(history)        # delay, then velocity noise
      u_cmd  = controller.control(t, x_meas)
      u = u_last + k (u_cmd - u_last)      # torque response; u_last = last APPLIED torque (0 at first)
      u = u + N(0, sigma_u) on actuated joints   # torque noise
      u_i = clip(u_i, -tl_i, tl_i)         # per joint; the passive joint's limit is 0
      u = u + perturbation[int(t / dt)]    # after the clip (may exceed the limit)
      x = RK4(x, u, dt); t += dt; record (t, x, u)

Readings taken from that code:
  * delay: n = int(delay / dt) + 1; if n > 1 the measurement is the recorded state n rows back
    (x_values[max(-n, -len)]), i.e. int(delay / dt) steps old, and the initial state until that
    many steps have passed; position and velocity are delayed together ("posvel",
    robustness_v2/benchmark_controller.py). The delays of v2 are whole steps.
  * the torque response uses the last applied torque (after noise, clip and perturbation);
  * the perturbation index is int(t / dt) of the accumulated t, which from step 1007 on is
    mostly one less than the step count (t accumulates slightly below k dt); reproduced;
  * the recorded torque is the applied one before the actuation matrix B, so a perturbation on
    the passive joint shows in the record but has no effect on the motion;
  * 10 s at dt = 0.002 give 5000 steps and 5001 states; the saved trajectory (performance CSV,
    scored) has the first 5000 rows, the robustness success test uses the final state x_5000.
Randomness uses numpy Generators seeded per run (the benchmark's global np.random streams are
not reproduced).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Protocol, runtime_checkable

import numpy as np

from ..closed_loop import periods_overrun, timed_call, wait_until

from .params import PendulumParams, leaderboard_params
from .plant import Plant

DT = 0.002
T_FINAL = 10.0
X0 = (0.0, 0.0, 0.0, 0.0)


@runtime_checkable
class BenchmarkController(Protocol):
    """What the benchmark runs (the benchmark's interface, not ddp_runtime.controller.Controller:
    its argument order is control(t, x)). ``reset()`` before each episode; ``control(t, x)`` is called every
    2 ms with the time t [s] (accumulated as t += 0.002) and the measured state x (4,) =
    (q1, q2, qd1, qd2) [rad, rad/s] and returns the commanded joint torques (2,) [N m] (the
    passive joint's entry is ignored; the benchmark clips to the limits)."""

    def reset(self) -> None: ...

    def control(self, t: float, x: np.ndarray) -> np.ndarray: ...


#: A picklable callable () -> BenchmarkController (e.g. a frozen dataclass with __call__), so that runs
#: can be sent to worker processes.
ControllerFactory = Callable[[], BenchmarkController]


@dataclass(frozen=True)
class Perturbation:
    """Gaussian torque pulses per joint: mu [s], sigma [s], amplitude [N m] (3 per joint in v2)."""

    mu: tuple[tuple[float, ...], tuple[float, ...]]
    sigma: tuple[tuple[float, ...], tuple[float, ...]]
    amplitude: tuple[tuple[float, ...], tuple[float, ...]]

    def array(self, t_final: float = T_FINAL, dt: float = DT) -> np.ndarray:
        """(2, len(arange(0, t_final, dt))) torque profile (perturbations.py
        get_gaussian_perturbation_array)."""
        t = np.arange(0.0, t_final, dt)
        out = np.zeros((2, len(t)))
        for j in range(2):
            for m, s, a in zip(self.mu[j], self.sigma[j], self.amplitude[j]):
                out[j] += a * np.exp(-np.power(t - m, 2.0) / (2.0 * s ** 2.0))
        return out


def random_perturbation(rng: np.random.Generator, t_final: float = T_FINAL, n_per_joint: int = 3,
                        min_t_dist: float = 1.0, sigma_minmax=(0.05, 0.1),
                        amplitude_minmax=(0.5, 5.0)) -> Perturbation:
    """As perturbations.py get_random_gauss_perturbation_array: 2 n pulse centres, each at least
    min_t_dist after the previous (the first after min_t_dist) plus U(0, wiggle) with
    wiggle = (t_final - (2n + 1) min_t_dist) / (2n), shuffled over the joints; sigma uniform in
    sigma_minmax; amplitude of magnitude uniform in amplitude_minmax with a random sign."""
    n = 2 * n_per_joint
    wiggle = (t_final - (n + 1) * min_t_dist) / n
    mu = []
    for i in range(n):
        prev = 0.0 if i == 0 else mu[-1]
        mu.append(prev + min_t_dist + rng.random() * wiggle)
    mu = np.array(mu)
    rng.shuffle(mu)
    mu = mu.reshape(2, n_per_joint)
    sigma = sigma_minmax[0] + rng.random((2, n_per_joint)) * (sigma_minmax[1] - sigma_minmax[0])
    span = amplitude_minmax[1] - amplitude_minmax[0]
    amp = rng.uniform(-span, span, size=(2, n_per_joint))
    amp += amplitude_minmax[0] * np.sign(amp)
    tup = lambda a: tuple(tuple(float(v) for v in row) for row in a)  # noqa: E731
    return Perturbation(tup(mu), tup(sigma), tup(amp))


@dataclass(frozen=True)
class Faults:
    """The fault models of robustness v2 (all off by default)."""

    vel_noise: float = 0.0  # rad/s, sigma of Gaussian noise on both measured velocities
    torque_noise: float = 0.0  # N m, sigma on the actuated joint(s)
    response: float = 1.0  # k of u = u_last + k (u_cmd - u_last)
    delay_steps: int = 0  # measured position and velocity this many 2 ms steps old
    perturbation: Perturbation | None = None
    seed: int | tuple | None = None  # noise stream: numpy SeedSequence entropy (an int or a tuple of ints)

    def describe(self) -> dict:
        d = {}
        if self.vel_noise:
            d["vel_noise"] = self.vel_noise
        if self.torque_noise:
            d["torque_noise"] = self.torque_noise
        if self.response != 1.0:
            d["response"] = self.response
        if self.delay_steps:
            d["delay_steps"] = self.delay_steps
        if self.perturbation is not None:
            d["perturbation"] = {"mu": self.perturbation.mu, "sigma": self.perturbation.sigma,
                                 "amplitude": self.perturbation.amplitude}
        return d


def delayed_measurement(history: list, delay_steps: int):
    """The state delay_steps rows before the newest of ``history`` (the initial state while fewer
    rows exist), as get_measurement with n_delay = delay_steps + 1."""
    n = delay_steps + 1
    if n > 1:
        return history[max(-n, -len(history))]
    return history[-1]


def torque_response(u_cmd, u_last, k: float):
    return tuple(ul + k * (uc - ul) for uc, ul in zip(u_cmd, u_last))


@dataclass
class Episode:
    """T (S+1,), X (S+1, 4) true states, U (S, 2) applied torques, X_meas (S, 4), U_cmd (S, 2)."""

    T: np.ndarray
    X: np.ndarray
    U: np.ndarray
    X_meas: np.ndarray
    U_cmd: np.ndarray
    controller_s: float
    plant_s: float
    error: str | None = None
    extra: dict = field(default_factory=dict)

    def saved_rows(self):
        """The trajectory as the benchmark saves it: the first S rows (T, X, U)."""
        S = len(self.U)
        return self.T[:S], self.X[:S], self.U


def run_episode(controller: BenchmarkController, params: PendulumParams | None = None, faults: Faults = Faults(),
                t_final: float = T_FINAL, dt: float = DT, x0=X0, robot: str = "pendubot",
                wrapper=None) -> Episode:
    """Simulate one episode. ``params``: the plant (default: the leaderboard's for ``robot``).
    ``wrapper``: optional object with control(t, x, inner) used instead of controller.control
    (the v3 resets). A controller exception or a non-finite state ends the episode early (error)."""
    p = params if params is not None else leaderboard_params(robot)
    plant = Plant(p)
    tl1, tl2 = plant.tl
    act = (tl1 != 0.0, tl2 != 0.0)
    rng = np.random.default_rng(np.random.SeedSequence(faults.seed)) if faults.seed is not None \
        else np.random.default_rng(0)
    pert = faults.perturbation.array(t_final, dt) if faults.perturbation is not None else None
    npert = pert.shape[1] if pert is not None else 0
    k = float(faults.response)
    vsig, usig = float(faults.vel_noise), float(faults.torque_noise)
    x = tuple(float(v) for v in x0)
    history = [x]
    Ts, Us, Xm, Uc = [0.0], [], [], []
    u_last = (0.0, 0.0)
    t = 0.0
    ctrl_s = plant_s = 0.0
    error = None
    controller.reset()
    # a controller with ``paced`` true (the entry's thread planner) runs in real time, as the
    # hardware loop runs it: call i no earlier than i dt after the first call returned; a call that
    # overruns makes the robot run late: the periods it overran see no call, the last torque held
    paced = bool(getattr(controller, "paced", False))
    clock0, calls, missed, bursts = None, 0, 0, []
    uc, u_sent = np.zeros(2), (0.0, 0.0)

    def plant_step(u):
        nonlocal x, t, plant_s, u_last
        c1 = time.perf_counter()
        if pert is not None:
            i = int(t / dt)
            if i < npert:
                u = (u[0] + pert[0, i], u[1] + pert[1, i])
        x = plant.step(x, u, dt)
        t += dt
        plant_s += time.perf_counter() - c1
        history.append(x)
        Ts.append(t)
        Us.append(u)
        Uc.append((float(uc[0]), float(uc[1])))
        u_last = u
        return all(math.isfinite(v) for v in x)

    while t < t_final:
        if clock0 is not None:
            late = periods_overrun(clock0, calls, dt)
            finite = True
            if late > 0:
                bursts.append((t, late))
            for _ in range(late):  # periods without a call: the torque sent last held
                if t >= t_final or not finite:
                    break
                Xm.append(Xm[-1])
                finite = plant_step(u_sent)
                calls += 1
                missed += 1
            if not finite:
                error = f"non-finite state at t = {t:.3f} s"
                break
            if t >= t_final:
                break
            wait_until(clock0 + calls * dt)
        xm = delayed_measurement(history, faults.delay_steps)
        if vsig > 0.0:
            nz = rng.normal(0.0, vsig, 2)
            xm = (xm[0], xm[1], xm[2] + nz[0], xm[3] + nz[1])
        xm_arr = np.array(xm)
        if wrapper is None:
            call = lambda: controller.control(t, xm_arr.copy())  # noqa: E731
        else:
            call = lambda: wrapper.control(t, xm_arr.copy(), controller)  # noqa: E731
        uc, error, c0, c1 = timed_call(lambda: np.asarray(call(), dtype=float).reshape(2))
        if error is not None:
            break
        ctrl_s += c1 - c0
        if paced and clock0 is None:  # the clock starts once the first plan exists
            clock0 = c1
        calls += 1
        u = torque_response((float(uc[0]), float(uc[1])), u_last, k)
        if usig > 0.0:
            nz = rng.normal(0.0, usig, 2)
            u = (u[0] + (nz[0] if act[0] else 0.0), u[1] + (nz[1] if act[1] else 0.0))
        u = (min(max(u[0], -tl1), tl1), min(max(u[1], -tl2), tl2))
        u_sent = u
        Xm.append(xm)
        if not plant_step(u):
            error = f"non-finite state at t = {t:.3f} s"
            break
    extra = {"missed_periods": missed, "missed_bursts": bursts} if paced else {}
    if callable(getattr(controller, "close", None)):  # (the thread planner's worker)
        controller.close()
    if callable(getattr(controller, "timing", None)):  # the controller's own call times by kind (the DDP entry's)
        extra["calls"] = controller.timing()
    return Episode(np.array(Ts), np.array(history), np.array(Us).reshape(-1, 2), np.array(Xm).reshape(-1, 4),
                   np.array(Uc).reshape(-1, 2), ctrl_s, plant_s, error, extra)


@dataclass(frozen=True)
class ZeroController:
    """Applies no torque (a trivial entry, for tests)."""

    def reset(self) -> None:
        pass

    def control(self, t: float, x: np.ndarray) -> np.ndarray:
        return np.zeros(2)


@dataclass(frozen=True)
class ZeroFactory:
    def __call__(self) -> ZeroController:
        return ZeroController()


@dataclass
class ReplayController:
    """Plays back a torque sequence (one entry per 2 ms call), for tests."""

    U: np.ndarray
    i: int = 0

    def reset(self) -> None:
        self.i = 0

    def control(self, t: float, x: np.ndarray) -> np.ndarray:
        u = self.U[min(self.i, len(self.U) - 1)]
        self.i += 1
        return np.asarray(u, dtype=float)


@dataclass(frozen=True)
class PDFactory:
    """A simple energy-free PD on the actuated joint towards a fixed angle (cheap test entry)."""

    robot: str = "pendubot"
    kp: float = 5.0
    kd: float = 0.5
    target: float = 1.0

    def __call__(self):
        return _PD(self)


class _PD:
    def __init__(self, f: PDFactory):
        self.f = f

    def reset(self) -> None:
        pass

    def control(self, t, x):
        f = self.f
        j = 0 if f.robot == "pendubot" else 1
        u = np.zeros(2)
        u[j] = f.kp * (f.target * math.sin(3.0 * t) - x[j]) - f.kd * x[2 + j]
        return u
