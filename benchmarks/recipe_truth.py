"""Training recipes against the truth: IMU-only RPE and 5 s drift of networks retrained with each recipe.

    .venv/bin/python benchmarks/recipe_truth.py --project DIR --recipes "batch_size=64,epochs=10" \
        "batch_size=16,epochs=8" [--seeds 0 1 2] [--variants plain gmm] [--datasets NAME ...]

benchmarks/learning_curve.py picks a recipe on held-out pseudo-labels, which share the labels' own
errors with the training edges (docs/training.md, "Batch size and schedule"). This is the check that
rule cannot make: for every recipe (train.* overrides) and seed, the train stage's own code
(stages/train.py) retrains each variant on DIR's pseudo-labels (models in a temporary directory, DIR
is only read), then the evaluate stage's IMU-only metrics of the network against the ground truth of
every sequence that has one. Only the training sequences' truth may choose a default (tracker issue
15); the test sequences' rows are there to report. Writes reports/recipe_truth.md and .csv.
"""

from __future__ import annotations

import _pinned  # noqa: F401  (first: the CPU code paths are pinned before numpy loads)

import argparse
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "stages"))


def _value(text: str):
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def parse_recipe(text: str) -> dict:
    """"batch_size=16,epochs=8,lr_schedule=cosine" -> {"batch_size": 16, "epochs": 8, "lr_schedule": "cosine"}."""
    out = {}
    for part in filter(None, text.split(",")):
        key, sep, value = part.partition("=")
        if not sep:
            raise SystemExit(f"--recipes {text!r}: expected key=value pairs separated by commas, got {part!r}")
        out[key.strip()] = _value(value.strip())
    return out


def truth_metrics(params, dataset: str, variant: str) -> list[dict]:
    """The network's IMU-only RPE (mm) and 5 s drift (m) on every sequence of the dataset with truth."""
    import evaluate as ev
    from kiss_imu.eval.variants import imu_only_metrics

    rows = []
    for role in ("train", "test"):
        for seq in params.sequences_of(dataset, role):
            t_imu, imu, _, gt = ev.sequence_inputs(params, seq)
            if gt is None:
                continue
            gyro, acc, _ = ev.corrected_imu(dataset, variant, imu, {})
            m, _ = imu_only_metrics(gt, gyro, acc, t_imu, params.evaluate, params.pgo.gravity, params.pgo.integration)
            rows.append({"role": role, "sequence": seq, "rpe_mm": 1e3 * m["rpe_m"], "drift_5s_m": m["drift_5s_m"]})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--project", type=Path, default=ROOT, help="a finished run whose params.yaml and data/ are read")
    ap.add_argument("--recipes", nargs="+", required=True, help='train.* overrides, e.g. "batch_size=16,epochs=8"')
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--variants", nargs="+", default=["plain", "gmm"], choices=["plain", "gmm"])
    ap.add_argument("--datasets", nargs="+", default=None)
    ap.add_argument("--out", type=Path, default=ROOT / "reports")
    a = ap.parse_args()
    import layout
    import train as train_stage
    from kiss_imu.config import load_params
    from kiss_imu.io.artifacts import write_text

    project = a.project.resolve()
    layout.DATA, layout.REPORTS = project / "data", project / "reports"  # read-only here
    base = load_params(project / "params.yaml")
    recipes = {r: parse_recipe(r) for r in a.recipes}
    for r, over in recipes.items():
        unknown = sorted(set(over) - set(type(base.train).model_fields))
        if unknown:
            raise SystemExit(f"--recipes {r!r}: {unknown} are not train.* params")
    rows, t0 = [], time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="recipe_truth.") as tmp:
        layout.MODELS = Path(tmp)
        for recipe, over in recipes.items():
            for seed in a.seeds:
                train = type(base.train).model_validate({**base.train.model_dump(), **over, "seed": seed})
                params = base.model_copy(update={"train": train})
                for dataset in a.datasets or base.dataset_names:
                    for variant in a.variants:
                        train_stage.main(params, [dataset, variant])
                        for r in truth_metrics(params, dataset, variant):
                            rows.append({"recipe": recipe, "seed": seed, "dataset": dataset, "variant": variant, **r})
                        print(f"{recipe} seed {seed} {dataset}/{variant} done ({time.perf_counter() - t0:.0f} s)",
                              flush=True)
    df = pd.DataFrame(rows)
    mean = df.groupby(["role", "sequence", "variant", "recipe"], sort=False)[["rpe_mm", "drift_5s_m"]].mean()
    table = mean.unstack("recipe")
    table.columns = [f"{m} {r}" for m, r in table.columns]
    md = ("# Training recipes against the truth (mean over seeds " + " ".join(map(str, a.seeds)) + ")\n\n"
          + table.reset_index().to_markdown(index=False, floatfmt=".4g")
          + "\n\nrpe_mm: IMU-only RPE (evaluate.rpe_interval_s), drift_5s_m: IMU-only drift over 5 s, of the "
          "variant's network retrained with each recipe on the project's pseudo-labels. Only the `train` rows' "
          "truth may choose a default.\n\n"
          f"Total {time.perf_counter() - t0:.0f} s. Reproduce: `.venv/bin/python benchmarks/recipe_truth.py "
          f"--project {project} --recipes " + " ".join(f'"{r}"' for r in a.recipes)
          + f" --seeds {' '.join(map(str, a.seeds))} --variants {' '.join(a.variants)}"
          + (f" --datasets {' '.join(a.datasets)}" if a.datasets else "") + "`\n")
    print(md)
    write_text(md, a.out / "recipe_truth.md")
    write_text(df.to_csv(index=False, lineterminator="\n", float_format="%.6g"), a.out / "recipe_truth.csv")


if __name__ == "__main__":
    main()
