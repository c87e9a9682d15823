"""Dynamics models, one module each, all with `step(state, action, params, dt_s) -> state`."""

from sim.dynamics import point_mass

# Registry: name -> module. The unicycle and quadrotor models join here.
MODELS = {"point_mass": point_mass}
