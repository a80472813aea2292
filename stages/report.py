"""report: reports/index.html (self-contained) and reports/*.csv from every stage's outputs.

Reads what exists and says in the page what does not, so it can run while other stages
are unfinished. CSVs: metrics.csv (sequence, role, variant, metric, value; the pgo stage's
end-of-sequence IMU bias estimates as variant `pgo`), ttests.csv
(paired t-tests on per-pose APE), label_errors.csv (per training sequence: ICP, PGO and label
per-edge error against ground truth, PGO share). Beside them, not DVC outputs because they change between
identical runs: run.html (git commit, package versions, stage timings) and timings.csv (from
reports/timings/*.json).
"""

from __future__ import annotations

import _stage  # first: it pins the numeric libraries' CPU paths before they load

import os

import layout
from kiss_imu.config.evaluate import ReportParams
from kiss_imu.config.params import TRAINED_VARIANTS
from kiss_imu.errors import ParamsError
from kiss_imu.io.artifacts import write_text
from kiss_imu.io.bias_truth import BIAS_TRUTH_FILE
from kiss_imu.report.build import build_report
from kiss_imu.report.csvs import METRICS_COLUMNS, TIMING_COLUMNS, TTEST_COLUMNS, csv_text
from kiss_imu.report.inputs import load_dataset, load_run, load_sequence
from kiss_imu.report.labels import LABEL_ERROR_COLUMNS

PACKAGES = ["kiss-imu", "numpy", "scipy", "pandas", "pyarrow", "torch", "scikit-learn", "kiss-icp", "small-gicp",
            "open3d", "rosbags", "evo", "dvc", "hydra-core", "pydantic"]


def _portable(text: str) -> str:
    """Paths relative to the project (missing inputs name their files): DVC outputs are then the
    same bytes from any checkout."""
    return text.replace(f"{layout.ROOT}{os.sep}", "")


def main(params, argv):
    if argv:  # the report covers every sequence: a stray argument is a mistake, not a key to ignore
        raise ParamsError(f"expected no arguments (this stage covers every sequence); got {argv}")
    report_params = getattr(params, "report", None) or ReportParams()
    sequences = [load_sequence(key, s.dataset, s.role, s.paper_name, layout.eval_dir(params, key),
                               # evaluate copies the ground truth it measured against: one dependency less
                               layout.eval_dir(params, key) / "gt.tum",
                               layout.labels_path(params, key), params.variants,
                               pgo_path=layout.refined_pgo_path(params, key),
                               # extract copies the simulator's true biases; real recordings have none
                               bias_truth_path=layout.extract_dir(params, key) / BIAS_TRUTH_FILE)
                 for key, s in params.sequences.items()]
    datasets = [load_dataset(name, d.paper_name, layout.gmm_dir(name), layout.motion_path(name),
                             {v: layout.model_dir(name, v) for v in params.trained_variants if v in TRAINED_VARIANTS})
                for name, d in params.datasets.items()]
    run = load_run(layout.ROOT, layout.ROOT / "params.yaml", layout.REPORTS / "timings", PACKAGES)
    report = build_report(sequences, datasets, run, params.variants, report_params,
                          params.evaluate.max_time_diff_s, params.labels.source)
    write_text(_portable(report.html), layout.REPORTS / "index.html")
    write_text(_portable(csv_text(report.metrics_rows, METRICS_COLUMNS)), layout.REPORTS / "metrics.csv")
    write_text(_portable(csv_text(report.ttest_rows, TTEST_COLUMNS)), layout.REPORTS / "ttests.csv")
    write_text(_portable(csv_text(report.label_rows, LABEL_ERROR_COLUMNS)), layout.REPORTS / "label_errors.csv")
    # Side files, not DVC outputs: they change between identical runs (docs/report.md).
    write_text(report.run_html, layout.REPORTS / "run.html")
    write_text(csv_text(report.timing_rows, TIMING_COLUMNS), layout.REPORTS / "timings.csv")


if __name__ == "__main__":
    _stage.run(main)
