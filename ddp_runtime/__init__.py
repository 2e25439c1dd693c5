"""Run-time side of the toolkit: load the generated 2R functions, solve with DDP, run the MPC.

Public entry points:
    load_model(robot, integrator) -> Model        (ddp_runtime.model)
    PhysicalParams, CostWeights, Bounds, ...      (ddp_runtime.types)
"""
from .functions import GeneratedLibraryError, StaleLibraryError  # noqa: F401
from .model import Model, load_model  # noqa: F401
from .types import Bounds, CostWeights, Integrator, PhysicalParams, Robot  # noqa: F401
