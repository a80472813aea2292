"""The report's information section: per recording, by how much the pose graph's variance-component
estimation rescaled each ICP information group (metrics.json `graph`, docs/math.md).

A factor s says the registration's claimed information was s times too high on that recording
(its sigmas sqrt(s) too small); 1 is a consistent model. The graph finds them from its own
residuals, no ground truth; benchmarks/bench_icp_information.py checks them against ground-truth
NEES. They tell a user how far to trust ICP on this scene, per axis group."""

from __future__ import annotations

import numpy as np

from kiss_imu.report.html import missing, table
from kiss_imu.report.inputs import SequenceInputs

PREFIX = "variance_scale_"
# Known groups in reading order (pgo.icp_rotation_groups: tilt_yaw, or one rotation group).
GROUP_ORDER = ("icp_tilt", "icp_yaw", "icp_rot", "icp_trans", "scan_tilt", "scan_yaw", "scan_rot", "scan_trans",
               "drift_trans")
VARIANT = "baseline"  # the raw IMU with the models' information: the pgo stage's graph on the refined edges


def variance_factors(s: SequenceInputs, variant: str = VARIANT) -> dict[str, float]:
    """{group: factor} of the variant's graph on this sequence (empty where it has none)."""
    graph = (((s.metrics or {}).get("variants") or {}).get(variant) or {}).get("graph") or {}
    return {k[len(PREFIX):]: float(v) for k, v in graph.items()
            if k.startswith(PREFIX) and isinstance(v, (int, float)) and not isinstance(v, bool)}


def information_section(sequences: list[SequenceInputs], variant: str = VARIANT) -> str:
    factors = {s.key: variance_factors(s, variant) for s in sequences}
    present = {g for f in factors.values() for g in f}
    groups = [g for g in GROUP_ORDER if g in present] + sorted(present - set(GROUP_ORDER))
    if not groups:
        return missing("The information table", f"no {variant} graph in metrics.json carries variance factors "
                       "(pgo.variance_estimation: 0, or the evaluation has not run)")
    rows = [[s.key, s.role] + [f"{factors[s.key][g]:.2f}" if np.isfinite(factors[s.key].get(g, np.nan)) else "n/a"
                               for g in groups] for s in sequences]
    head = ["sequence", "role"] + [g.replace("_", " ") for g in groups]
    return (table(head, rows, table_id="information-table", name_cols=2)
            + f'<p class="note">Variance factors of the ICP information in the {variant} graph, per recording: '
            "factor s = the registration claimed s times too much information (sigmas sqrt(s) too small); 1 = "
            "consistent. icp: each edge's own error; scan: each scan's registration error, shared by its two "
            "edges with opposite signs. drift: the persistent part of each edge's translation error, where the "
            "recording shows one (pgo.icp_drift; n/a: none found). tilt / yaw: rotation about the two level IMU "
            "axes / the vertical one. "
            "Found from the graph's own residuals, no ground truth (docs/math.md, 'Information from sensor "
            "models').</p>")
