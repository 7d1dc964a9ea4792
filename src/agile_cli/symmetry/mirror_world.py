"""The `mirror` pipeline stage (Fig. 5E): a run's impact-test result becomes its composite
controller, `RUN/mirror/composite.pt` (the trained policy, its mirror-world network and the
roll selector, run on the advantage side and the other side respectively).

The controller itself, with its roll convention, advantage mapping and hysteresis, is
`control.composite`; import its names from there.
"""

from __future__ import annotations

import io
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from agile_cli.control.composite import DEFAULT_BAND, composite_payload
from agile_cli.run.layout import COMPOSITE_FILE
from agile_cli.run.run import load_policy, resolved_dict
from agile_cli.run.stages import StageError, inputs_hash, require_complete, run_checkpointed, stage_dir
from agile_cli.symmetry.impact_test import RESULT_FILE, read_result
from agile_cli.tracking.manifest import atomic_write_bytes, code_version, config_hash


# ----------------------------------------------------------------------------- stage
def mirror_stage(run_dir: Path, band: float = DEFAULT_BAND, *, force: bool = False,
                 log: Callable[[str], None] = print) -> dict[str, Any]:
    """The `mirror` stage: build the composite controller from the impact-test result.

    Needs a complete impact-test stage with a decided advantage side (StageError
    otherwise). Writes `RUN/mirror/composite.pt` and the stage marker. The default band
    of 0.05 rad is a choice of this reproduction (the paper gives none): wider than the
    roll jitter of a standing trot, far narrower than the tilts of a push.
    """
    run_dir = Path(run_dir)
    require_complete(run_dir, "impact-test")
    impact = read_result(run_dir)
    if impact.result == "undecided":
        raise StageError(
            f"run {run_dir.name}: the impact test was undecided after {len(impact.rounds)} rounds, so there is "
            "no advantage side to mirror; rerun `agile impact-test --force` with more replicas or rounds"
        )
    if not impact.significant:
        p = "unknown (a result from before p-values were recorded)" if impact.p_value is None else f"{impact.p_value:.3g}"
        log(f"warning: the impact test's {impact.result} advantage is not significant (Fisher p = {p} >= 0.05); "
            "the mirror world may mirror noise: more replicas (agile impact-test --replicas N --force) give a firmer side")
    actor, cfg, source = load_policy(run_dir)
    result_path = stage_dir(run_dir, "impact-test") / RESULT_FILE
    h = inputs_hash({"band": band}, Path(source), result_path, code_version())
    summary = {"result": impact.result, "v_max": impact.v_max, "rounds": len(impact.rounds)}

    def build(out: Path) -> list[Path]:
        payload = composite_payload(actor, impact.result, band, resolved_dict(cfg), policy_source=source,
                                    impact_test=summary)
        buffer = io.BytesIO()
        torch.save(payload, buffer)
        path = out / COMPOSITE_FILE
        atomic_write_bytes(path, buffer.getvalue())
        return [path]

    stage = run_checkpointed(run_dir, "mirror", h, config_hash({"band": band}), build, force=force, log=log)
    return {"skipped": stage.skipped, "advantage": impact.result, "band": band,
            "advantage_p_value": impact.p_value, "advantage_significant": impact.significant,
            "path": str(stage_dir(run_dir, "mirror") / COMPOSITE_FILE)}

