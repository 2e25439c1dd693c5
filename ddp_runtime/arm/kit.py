"""The arm's model kit (issue 23, item 3): what the 2R arm's family (pendubot, acrobot) brings to
the experiments, the hooks of ddp_runtime.kits.ModelKit. Its PhysicalParams by default (Table
4.1) or from a robot file (arm.robot_file); its online estimation (arm.estimation) in the
realistic setting; the controller's variant (the rigid model or its friction variant, explicit or
implicit: from the parameters, the friction step and the identification; found by the manifest's
variant fields, ddp_runtime.variants); the fully actuated arm (or
MuJoCo) as the plant; the rigid-body part of the parameters for the rescue gain; the
benchmark's height rule; its own drawings (arm.plotting).

This module satisfies the protocol structurally and imports nothing above the arm (not
ddp_runtime.kits, which registers ARM_KIT): the dependencies go kits -> arm.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from pathlib import Path

from ..options_schema import ConfigError, PlantSim
from .params import PhysicalParams, Robot, arm_model_name, friction_model_name

#: the arm's models with a swing-up task (its own estimation, faults and drawings apply)
ARM_MODELS = ("pendubot", "acrobot")


def robot_description(name_or_file):
    """A RobotDescription from a preset name (ddp_runtime/arm/robots) or a TOML file; ConfigError
    (one line naming the file and the key) otherwise."""
    from .robot_file import PRESETS, RobotFileError, load_robot_file, preset
    try:
        if str(name_or_file) in PRESETS:
            return preset(str(name_or_file))
        return load_robot_file(name_or_file)
    except RobotFileError as exc:
        raise ConfigError(str(exc)) from None


@dataclass(frozen=True)
class ArmKit:
    """The 2R arm's kit (ddp_runtime.kits.ModelKit)."""

    family: str = "arm"
    models: tuple = ARM_MODELS
    brings: tuple = ("robot files", "MuJoCo")

    def experiment_error(self, name: str) -> str | None:
        """The arm's two test models (arm_full, arm_linear) have no swing-up experiment."""
        if name in (Robot.FULL.value, Robot.LINEAR.value):
            return "swing-up experiments of the arm are defined for the pendubot and the acrobot"
        return None

    def default_params(self, name: str) -> PhysicalParams:
        """Table 4.1's arm (arm.params.PhysicalParams)."""
        return PhysicalParams()

    def configure(self, name: str, cfg: dict, *, realistic: bool, estimation_enabled: bool | None,
                  robot_file=None, plant_robot_file=None) -> dict:
        """The controller's and the plant's PhysicalParams (the robot files' or the defaults; the
        plant's file, if any, only the plant's), u_max from the controller's robot file below the
        config's [<model>] u_max, and the online estimation in the realistic setting when
        [estimation] enabled (or ``estimation_enabled``)."""
        out = {}
        arm_desc = robot_description(robot_file) if robot_file is not None else None
        plant_desc = robot_description(plant_robot_file) if plant_robot_file is not None else None
        if arm_desc is not None:  # defaults < robot file < --config < flags
            try:
                limit = arm_desc.torque_limit(name)
            except ValueError as exc:
                raise ConfigError(f"{arm_desc.source or arm_desc.name}: {exc}") from None
            out["u_max"] = cfg.get(name, {}).get("u_max", limit.tolist())
        est = dict(cfg.get("estimation", {}))
        enabled = est.pop("enabled", False)  # (defaults.toml: true)
        if estimation_enabled is not None:
            enabled = estimation_enabled
        if enabled and realistic:
            from .estimation import EstimationOptions
            try:
                out["estimation"] = EstimationOptions(**est)
            except (TypeError, ValueError) as exc:
                raise ConfigError(f"[estimation]: {exc}") from None
        ctrl_params = arm_desc.params() if arm_desc is not None else self.default_params(name)
        plant_params = plant_desc.params() if plant_desc is not None else ctrl_params
        out.update(controller_params=ctrl_params, plant_params=plant_params)
        return out

    def controller_tables(self, robot_file) -> dict:
        """The robot file's [controller] tables (e.g. realaigym_c1's friction model and its
        identification); {} without a robot file."""
        return {} if robot_file is None else robot_description(robot_file).controller_tables

    def check_config(self, config) -> None:
        """The arm has a MuJoCo plant: nothing to refuse."""

    def controller_model(self, config, generated_dir=None) -> tuple[str, object]:
        """The rigid model unless the parameters have Coulomb friction or a rotor (then its variant
        with friction = config.friction_step, explicit or implicit: arm.params.arm_model_name, from
        the manifest of ``generated_dir``, None: the default directory); identifying friction or
        the rotor plans with the friction model from the start (friction: with the law's slope
        kf = estimation.friction_slope)."""
        params = config.controller_params
        name = arm_model_name(config.model, params, config.friction_step, generated_dir=generated_dir)
        est = config.estimation
        if est is not None and est.identify and (est.friction or est.rotor):
            if est.friction:
                params = replace(params, kf=est.friction_slope)
            name = friction_model_name(name, config.friction_step, generated_dir=generated_dir)
        return name, params

    def rigid_params(self, params):
        """The rigid-body part: a gain that does not lean on the steep friction law's damping near
        rest (docs/friction.md)."""
        return replace(params, cf1=0.0, cf2=0.0)

    def plant(self, config, params, generated_dir=None):
        """The fully actuated arm (torque disturbances reach the passive joint; with friction and
        rotor terms when ``params`` have them), or the arm in MuJoCo (from ``params`` or the
        user's MJCF file)."""
        actuation = Robot(config.model).actuation
        if config.plant.sim is PlantSim.MUJOCO:
            from .mujoco_plant import MujocoArmPlant, MujocoPlant
            from .robot_file import RobotDescription
            if config.plant.mjcf is not None:
                mj = MujocoPlant.from_file(config.plant.mjcf, joints=config.plant.mjcf_joints, actuators=config.plant.mjcf_actuators)
            else:
                # the plant applies what it is given (the controller keeps the limits): no motor limit here
                mj = MujocoPlant(RobotDescription.from_params(params, (1e3, 1e3), name="plant"))
            return MujocoArmPlant(mj, actuation)
        from ..plant import PlantConfig, SimulatedPlant
        pc = PlantConfig(kind=config.plant_kind, substeps=config.plant.substeps, params=params)
        return SimulatedPlant(arm_model_name(Robot.FULL.value, params, generated_dir=generated_dir), pc, actuation,
                              generated_dir)

    def estimator(self, config, model, params):
        """The online estimation (arm.estimation.OnlineEstimator) when config.estimation is active,
        on its own Model (the same library, its own function buffers: it runs on the control
        thread, also while the thread planner's solver runs)."""
        if config.estimation is None or not config.estimation.active:
            return None
        from ..model import Model
        from .estimation import OnlineEstimator
        own = Model(model.library, model.integrator, model.params, model.dt)
        return OnlineEstimator(own, params, config.dt, config.estimation)

    def estimation_summary(self, config, estimator) -> dict:
        """What the online estimation did: its options, the base parameters (nominal, final, their
        relative standard deviations), the model updates, the filter's inflations and friction."""
        from .estimation import BASE_NAMES, base_parameters
        out = {"enabled": True, "options": asdict(config.estimation), "base_parameter_names": list(BASE_NAMES),
               "theta_nominal": base_parameters(config.controller_params).tolist(), "model_updates": 0}
        idf = estimator.identifier
        if idf is not None:
            out.update(theta_final=idf.theta().tolist(), theta_relative_std=idf.relative_std(),
                       model_updates=len(estimator.updates), unrealisable_estimates=idf.rejected)
        if estimator.filter is not None:
            out["filter_inflations"] = estimator.filter.inflations
            if estimator.filter.estimate_friction:  # the filter's cf1, cf2 (N m) at the end
                out["filter_cf"] = estimator.filter.cf.tolist()
            if estimator.filter.estimate_damping:  # the filter's b1, b2 (N m s/rad) at the end
                out["filter_b"] = estimator.filter.b.tolist()
        return out

    def extra_summary(self, config, run, plant_params, error: str | None) -> dict:
        """The benchmark's height rule on the simulated robot's links (fails with the run's error)."""
        from .height_rule import height_rule
        rule = height_rule(run.t, run.X, plant_params.l1, plant_params.l2).as_dict()
        if error is not None:
            rule["success"] = False
        return {"height_rule": rule}

    def draw(self, result, out: Path, title: str) -> None:
        """frames.png (the arm's strip of frames) and arm.gif."""
        from . import plotting
        plotting.plot_frames_strip(result.run.t, result.run.X, out / "frames.png", title=title)
        plotting.save_arm_gif(result.run.t, result.run.X, out / "arm.gif", title=title)


#: the arm's kit (registered by ddp_runtime.kits)
ARM_KIT = ArmKit()
