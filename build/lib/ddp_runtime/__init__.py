"""Run-time side of the toolkit: load generated models, solve with DDP, run the MPC.

Public entry points:
    load_model(name, integrator) -> Model          (ddp_runtime.model; names from the manifest)
    Params, CostWeights, Bounds, ...               (ddp_runtime.types)
    PhysicalParams, Robot                          (ddp_runtime.arm.params: the 2R arm's)
"""
from .arm.params import PhysicalParams, Robot  # noqa: F401
from .functions import GeneratedLibraryError, StaleLibraryError  # noqa: F401
from .model import Model, load_model  # noqa: F401
from .types import Bounds, CostWeights, Integrator, Params  # noqa: F401
