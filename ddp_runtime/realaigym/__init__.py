"""A re-implementation of the RealAIGym double-pendulum benchmark (v2 performance and robustness,
v3 global), independent of the project's own plant. See scoring.py and simulate.py for the
protocol and the readings taken where the benchmark's code decides."""
