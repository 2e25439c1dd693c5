"""The default box-QP controller swings up the arm in MuJoCo (the plant owns its state: the
closed loop resets it once, at the start, and never overwrites it)."""
from __future__ import annotations

import mujoco  # noqa: F401  (a missing MuJoCo must fail this module, not skip it)
import pytest

from ddp_runtime import experiments
from ddp_runtime.arm.mujoco_plant import MujocoArmPlant

CASES = [("paper_arm", "pendubot"), ("paper_arm", "acrobot"),
         ("realaigym_c1_rigid", "pendubot"), ("realaigym_c1_rigid", "acrobot")]


@pytest.mark.slow
@pytest.mark.parametrize("arm_name,robot", CASES, ids=[f"{a}-{r}" for a, r in CASES])
def test_default_controller_swings_up_in_mujoco(arm_name, robot, monkeypatch):
    """The paper arm (5 / 3.5 N m), and RealAIGym's C.1 arm without rotor and friction (6 N m) with
    the same default weights; the controller's model has the arm's parameters (--robot-file)."""
    plants = []
    build = experiments.build_plant

    def recording(*args, **kwargs):
        plants.append(build(*args, **kwargs))
        return plants[-1]

    monkeypatch.setattr(experiments, "build_plant", recording)
    cfg = experiments.make_config(robot, "boxqp", duration=5.0, robot_file=arm_name, plant_sim="mujoco")
    result = experiments.run_swingup(cfg)
    s = result.summary
    assert len(plants) == 1 and isinstance(plants[0], MujocoArmPlant)
    print(f"{arm_name} {robot} in MuJoCo: success {s.success}, upright from {s.t_upright} s, "
          f"resets {plants[0].resets}, step p50 {s.step_ms.p50:.2f} ms, wall {s.wall_s:.1f} s")
    assert s.success, s
    assert plants[0].resets == 1 and s.plant == "mujoco"
    assert s.bound_violations == 0
