"""The run layer: run directories read (`run.Run`) and stage markers (`run.stages`)."""
