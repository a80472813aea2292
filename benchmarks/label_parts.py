"""Which part of the pseudo-labels keeps a self-supervised network from the supervised one's accuracy?

    .venv/bin/python benchmarks/label_parts.py [--datasets wheeled] [--seeds 0 1] [--parts ...]   # after `dvc repro`

The train stage's own code (stages/train.py) trains `plain` on the pipeline's pseudo-labels with
one part of every interval's label states swapped for the simulator's truth at the same scan times,
and the IMU-only RPE (the evaluate stage's protocol) of the result is read on the dataset's unseen
sequences. Models go to a temporary directory; the pipeline's models/ are not touched. Parts:

- labelled:  the pseudo-labels as the train stage reads them;
- velocity:  the truth's body-frame velocities, put in the labels' attitude (frames stay consistent);
- relative:  the truth's relative pose of each interval, from the labelled start state;
- pose:      the truth's attitudes and positions, the labels' body-frame velocities;
- tilt:      the truth's roll and pitch under the labels' yaw, all else as labelled;
- truth:     every state the truth's (the `supervised` network's labels, trained without its weights).

A part whose swap brings the RPE to `supervised`'s is what the labels lack. This reads ground truth
throughout: it diagnoses, it picks no default. Prints and writes reports/label_parts.md and .csv.
"""

from __future__ import annotations

import _pinned  # noqa: F401  (first: the CPU code paths are pinned before numpy loads)

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "stages"))

PARTS = ("labelled", "velocity", "relative", "pose", "tilt", "truth")


def _body(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """World vectors (E,3) into the body frames R (E,3,3)."""
    return np.einsum("nji,nj->ni", R, v)


def _world(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.einsum("nij,nj->ni", R, v)


def with_yaw_of(R_tilt: np.ndarray, R_yaw: np.ndarray) -> np.ndarray:
    """Attitudes with R_tilt's roll and pitch and R_yaw's yaw (z-y-x Euler angles, world z up)."""
    e = Rotation.from_matrix(R_tilt).as_euler("ZYX")
    e[:, 0] = Rotation.from_matrix(R_yaw).as_euler("ZYX")[:, 0]
    return Rotation.from_euler("ZYX", e).as_matrix()


def swap_part(labels, truth, part: str):
    """`labels` (EdgeStates) with `part` (PARTS) taken from `truth` (EdgeStates at the same times).

    An interval is usable where both are. `labels` is changed in place and returned."""
    s, g = labels, truth
    if part == "velocity":
        s.v_i, s.v_j = _world(s.R_i, _body(g.R_i, g.v_i)), _world(s.R_j, _body(g.R_j, g.v_j))
    elif part == "relative":
        dR = np.einsum("nji,njk->nik", g.R_i, g.R_j)
        dp = _body(g.R_i, g.p_j - g.p_i)
        s.R_j, s.p_j = s.R_i @ dR, s.p_i + _world(s.R_i, dp)
    elif part == "pose":
        v_i, v_j = _body(s.R_i, s.v_i), _body(s.R_j, s.v_j)
        s.R_i, s.p_i, s.R_j, s.p_j = g.R_i, g.p_i, g.R_j, g.p_j
        s.v_i, s.v_j = _world(g.R_i, v_i), _world(g.R_j, v_j)
    elif part == "tilt":
        s.R_i, s.R_j = with_yaw_of(g.R_i, s.R_i), with_yaw_of(g.R_j, s.R_j)
    elif part == "truth":
        s.R_i, s.p_i, s.v_i, s.R_j, s.p_j, s.v_j = g.R_i, g.p_i, g.v_i, g.R_j, g.p_j, g.v_j
    elif part != "labelled":
        raise SystemExit(f"--parts {part!r}: expected some of {list(PARTS)}")
    s.usable = s.usable & g.usable
    return s


def states_with(part: str, labelled_states):
    """A stand-in for stages/train.py's `sequence_states` that swaps `part` (PARTS) of the states
    `labelled_states` gives for the truth's at the same scan times."""
    import layout

    from kiss_imu.io.artifacts import read_frame_checked
    from kiss_imu.train.dataset import GT_COLUMNS, ground_truth_states

    def states(params, seq, variant):
        st, src = labelled_states(params, seq, variant)
        if st is None or part == "labelled":
            return st, src
        gt_file = layout.extract_dir(params, seq) / "gt.parquet"
        if not gt_file.exists():
            raise SystemExit(f"{seq}: no ground truth ({gt_file}); this benchmark needs the simulator's")
        gt = read_frame_checked(gt_file, GT_COLUMNS, what="ground truth")
        return swap_part(st, ground_truth_states(gt, st.t_i_ns, st.t_j_ns, where=str(gt_file)), part), src
    return states


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--datasets", nargs="+", default=["wheeled"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--parts", nargs="+", default=list(PARTS), choices=PARTS)
    args = ap.parse_args()
    import layout
    import train as train_stage
    from seed_spread import unseen_rpe_mm

    from bench_icp_drift import publish
    from kiss_imu.config import load_params

    base = load_params(ROOT / "params.yaml")
    unknown = sorted(set(args.datasets) - set(base.dataset_names))
    if unknown:
        raise SystemExit(f"--datasets {unknown}: not in params.yaml; expected some of {base.dataset_names}")
    labelled_states = train_stage.sequence_states

    rows = []
    with tempfile.TemporaryDirectory(prefix="label_parts.") as tmp:
        layout.MODELS = Path(tmp)  # retrained models stay out of the pipeline's models/
        for dataset in args.datasets:
            raw = {k: v for k, v in unseen_rpe_mm(base, dataset, None).items()
                   if not k.endswith(("_rare", "_common", "_rare_share"))}
            for part in args.parts:
                train_stage.sequence_states = states_with(part, labelled_states)
                for seed in args.seeds:
                    params = base.model_copy(update={"train": base.train.model_copy(update={"seed": seed})})
                    train_stage.main(params, [dataset, "plain"])
                    rpe = unseen_rpe_mm(params, dataset, "plain")
                    new = [{"dataset": dataset, "part": part, "seed": seed, "sequence": seq, "rpe_mm": rpe[seq],
                            "raw_rpe_mm": mm, "vs_raw_pct": 100 * (rpe[seq] / mm - 1)} for seq, mm in raw.items()]
                    rows += new
                    print(f"{dataset} {part} seed {seed}: " + ", ".join(
                        f"{r['sequence']} {r['rpe_mm']:.3f} mm ({r['vs_raw_pct']:+.1f} %)" for r in new), flush=True)
        train_stage.sequence_states = labelled_states
    df = pd.DataFrame(rows)
    md = ("# Which part of the pseudo-labels limits the networks (`plain`, IMU-only RPE on unseen sequences, mm)\n\n"
          "One part of the label states swapped for the simulator's truth (benchmarks/label_parts.py's "
          "docstring); vs_raw_pct: against the raw IMU.\n\n"
          + df.to_markdown(index=False, floatfmt=".3f"))
    publish("label_parts", md, df, f"--datasets {' '.join(args.datasets)} --seeds {' '.join(map(str, args.seeds))} "
                                   f"--parts {' '.join(args.parts)}")


if __name__ == "__main__":
    main()
