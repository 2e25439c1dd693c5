"""The benchmark entry's measurement-delay estimate: ddp_runtime/delay.py (DelayEstimator, an
Estimator of the controller stack for any model with one control and a state [q, qd]); kept here
under its old import path."""
from __future__ import annotations

from ..delay import DelayEstimator  # noqa: F401 (re-exported)
