"""What belongs to the 2R arm (pendubot, acrobot) and to no other model: its physical parameters
and presets, its online base-parameter identification, its fault model and its drawings.
The solver, the controller and the experiments know nothing of it."""
