"""The names a user chooses among, defined once: presets, terrains, controllers, export
formats, train-time symmetry modes, run statuses and the evaluation's experiments.

The modules that own each concept (`rl.config`, `env.terrain`, `export`, `tracking.manifest`)
take their names from here, and the CLI turns them into typed choice options, so `--help`
lists the values and shell completion offers them. This module imports nothing: the CLI
reads it without loading the simulator or torch.
"""

PRESETS: tuple[str, ...] = ("smoke", "small", "paper")
# A run's stages, in their order (run/stages.py marks them, pipeline/registry.py runs them)
STAGES: tuple[str, ...] = ("train", "curriculum", "impact-test", "mirror", "evaluate", "export")
TRAINING_STAGES: tuple[str, ...] = STAGES[:2]  # the stages that train (env/seeding.py numbers their env seeds)
TRAINING_TERRAINS: tuple[str, ...] = ("flat", "slopes", "steps")  # the paper's (Fig. 5C)
# beyond the paper, for training only: cobbles (25 cm stones, tops +-4 cm; env/terrain.py)
EXTRA_TRAINING_TERRAINS: tuple[str, ...] = ("cobbles",)
EVALUATION_TERRAINS: tuple[str, ...] = ("rough", "tiles", "soft", "slopes20", "slippery")
TERRAINS: tuple[str, ...] = TRAINING_TERRAINS + EXTRA_TRAINING_TERRAINS + EVALUATION_TERRAINS
CONTROLLERS: tuple[str, ...] = ("policy", "composite")  # the trained network; with the mirror world (Fig. 5E)
EXPORT_FORMATS: tuple[str, ...] = ("onnx", "pt2")
SYMMETRY_MODES: tuple[str, ...] = ("none", "augment", "loss")
MOTORS: tuple[str, ...] = ("ideal", "a1")  # robot/a1.py: DriveGains.motor
RUN_STATUSES: tuple[str, ...] = ("running", "finished", "interrupted", "failed")
# The evaluation suite's experiments, in its order (`evaluation.experiments.EXPERIMENTS` holds them)
EXPERIMENTS: tuple[str, ...] = ("linear_speed", "angular_speed", "omnidirectional", "command_grid", "foot_trajectories",
                                "disturbance", "roll_recovery", "drop", "terrains", "breaking_points", "energy", "rope")
