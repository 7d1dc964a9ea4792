"""The machine a benchmark ran on, as every `agile bench ... --json` reports it."""

from __future__ import annotations

import os

from agile_cli.rl.config import cpu_supports_bf16
from agile_cli.tracking.manifest import cpu_model


def bench_machine() -> dict:
    """CPUs, the processor's model and whether it has bf16 matmuls: the same code takes ~2x the
    seconds per epoch where `network.bf16 = "auto"` resolves to false (docs/measurements.md)."""
    return {"cpus": os.cpu_count(), "processor": cpu_model(), "bf16": cpu_supports_bf16()}
