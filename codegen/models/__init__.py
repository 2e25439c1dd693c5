"""Shipped model specifications: name -> ModelSpec."""
from __future__ import annotations

from . import arm2r, cart_double_pendulum, cartpole, planar_quadrotor

SHIPPED = {s.name: s for s in (*arm2r.SPECS, cartpole.SPEC, cart_double_pendulum.SPEC, planar_quadrotor.SPEC)}
