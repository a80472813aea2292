"""Learning curves of the IMU network over a small recipe grid (epochs, lr, segment_intervals).

    .venv/bin/python benchmarks/learning_curve.py [--project DIR] [--epochs 40] [--lrs 1e-3 3e-3]
        [--segments 1 5 10] [--eval-segments 1 10] [--gmm] [--datasets wheeled quadruped]

For every dataset of DIR/params.yaml (default DIR: this repository) and the `plain` variant (`--gmm`
adds `gmm`), the train stage's own code (stages/train.py: sequence_states, sequence_samples;
kiss_imu.train: build_interval_set, fit) trains one network per (lr, segment_intervals) for
`--epochs` epochs on DIR's pseudo-labels; everything else is DIR's train params. No ground truth is
read. A run's weights after epoch e equal those of an e-epoch run (constant lr, epoch e's batch order
from (seed, e)), so one run gives the whole curve. Under `--schedule cosine` the lr of every step
depends on the run's length, so each of `--budgets` is a run of its own.

Validation losses at different segment lengths are not comparable (a longer segment integrates
more IMU error and more covariance). So after every epoch each network is also scored on fixed
validation protocols: the project's loss on the same held-out edges (the split is by edge first,
kiss_imu.train.dataset.split_segments, so every segment length holds out the same edges) cut into
segments of `--eval-segments` intervals. Every model is then compared on the same samples with the
same loss, whatever it was trained on.

Writes reports/learning_curve.md and .csv (one row per run), reports/learning_curve_epochs.csv
(one row per run and epoch) and reports/learning_curve_recipes.csv (per run and epochs = 8, 10, 12, 14, 16,
20, 30, 40 and --epochs: the checkpoint the train stage would keep with that many epochs, its fixed-protocol
losses and its training time). DIR's data/ and models/ are only read: models go to a temporary
directory.
"""

from __future__ import annotations

import _pinned  # noqa: F401  (first: the CPU code paths are pinned before numpy loads)

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "stages"))


def load_sets(params, dataset: str, variant: str, lengths: list[int]):
    """({L: (train_set, val_set)} of a dataset at each segment length, built by the train stage's code,
    the train section the stage would train with: its densities' start measured on these recordings).
    The first held-out edge of every sequence must be the same at every length (checked)."""
    import layout
    import train as train_stage
    from kiss_imu.io.artifacts import read_frame_checked
    from kiss_imu.train.dataset import IMU_COLUMNS, build_interval_set

    p = params.train
    weights_df = None
    if variant in ("gmm", "supervised"):
        from kiss_imu.motion.weights import window_weights_at
        weights_df = read_frame_checked(layout.gmm_dir(dataset) / "weights.parquet",
                                        ("sequence", "t_start_ns", "t_end_ns", "weight"), what="GMM weights")
    inputs = []
    for seq in params.sequences_of(dataset, "train"):
        states, _ = train_stage.sequence_states(params, seq, variant)
        if states is None:
            continue
        imu = read_frame_checked(layout.extract_dir(params, seq) / "imu.parquet", IMU_COLUMNS, what="IMU table")
        imu = (imu["t_ns"].to_numpy(np.int64), imu[list(IMU_COLUMNS[1:])].to_numpy(np.float64))
        wf = ((lambda a, b, seq=seq: window_weights_at(weights_df, a, b, sequence=seq)) if weights_df is not None
              else (lambda a, b: np.ones(len(a))))
        inputs.append((seq, states, imu, wf))
    if not inputs:
        raise SystemExit(f"dataset {dataset!r}, variant {variant!r}: no training sequence has labels; run `dvc repro` first")
    p_stage = train_stage.train_params_for(params, dataset, {seq: imu for seq, _, imu, _ in inputs},
                                           np.concatenate([(st.t_j_ns - st.t_i_ns) * 1e-9 for _, st, _, _ in inputs]))
    sets, val_start = {}, {}
    for L in lengths:
        pl = p.model_copy(update={"segment_intervals": L})
        tr_parts, va_parts = [], []
        for seq, states, imu, wf in inputs:
            tr, va, _ = train_stage.sequence_samples(seq, states, imu, wf, pl)
            tr_parts.append(tr)
            va_parts.append(va)
            val_start[(seq, L)] = int(va.states.t_i_ns.min()) if len(va.states) else None
        ctx = p.network.context
        step = params.pgo.integration  # as the train stage builds them
        sets[L] = (build_interval_set(tr_parts, ctx, step), build_interval_set(va_parts, ctx, step))
    for seq, *_ in inputs:  # the held-out edges must be the same at every length
        starts = {val_start[(seq, L)] for L in lengths}
        if len(starts) != 1:
            raise AssertionError(f"{seq}: validation starts at {starts} for lengths {lengths}")
    return sets, p_stage


def run_one(p_stage, dataset: str, lr: float, L: int, epochs: int, sets: dict, eval_lengths: list[int],
            tmp: Path, schedule: str = "constant") -> tuple[dict, list[dict]]:
    from kiss_imu.model.device import pick_device
    from kiss_imu.model.network import build_network
    from kiss_imu.train.loop import evaluate, fit

    p = p_stage.model_copy(
        update={"lr": lr, "segment_intervals": L, "epochs": epochs, "lr_schedule": schedule})
    train_set, val_set = sets[L]
    ckpt = tmp / f"{dataset}-{lr:g}-{L}.pt"
    ckpt.unlink(missing_ok=True)
    device = pick_device(p.device)
    probe = build_network(p.network, p.seed).to(device)
    common: list[dict] = []
    eval_s = [0.0]

    def on_epoch_end(epoch: int) -> None:
        # The checkpoint fit() has just written holds this epoch's weights.
        t0 = time.perf_counter()
        probe.load_state_dict(torch.load(ckpt, map_location="cpu", weights_only=False)["net"])
        common.append({f"val{E}_loss": evaluate(probe, sets[E][1], p, device)["loss"] for E in eval_lengths})
        eval_s[0] += time.perf_counter() - t0

    t0, c0 = time.perf_counter(), time.process_time()
    res = fit(train_set, val_set, p, checkpoint=ckpt, on_epoch_end=on_epoch_end)
    wall = time.perf_counter() - t0 - eval_s[0]
    cpu = time.process_time() - c0
    ckpt.unlink(missing_ok=True)
    steps_per_epoch = math.ceil(len(train_set) / p.batch_size)
    curve = []
    for row, c in zip(res.curves, common):
        curve.append({"dataset": dataset, "lr": lr, "segment_intervals": L, "schedule": schedule,
                      "run_epochs": epochs, "epoch": row["epoch"],
                      "train_loss": row["train_loss"], "val_loss": row["val_loss"], **c,
                      "adam_steps": row["epoch"] * steps_per_epoch - sum(r["skipped_batches"] for r in
                                                                         res.curves[:row["epoch"]])})
    best = res.metrics["best_epoch"]
    summary = {"dataset": dataset, "lr": lr, "segment_intervals": L, "schedule": schedule, "run_epochs": epochs,
               "n_train": len(train_set),
               "n_val": len(val_set), "best_epoch": best, "best_val_loss": res.metrics["best_val_loss"],
               "adam_steps_to_best": curve[best - 1]["adam_steps"], "adam_steps": curve[-1]["adam_steps"],
               "train_wall_s": wall, "cpu_s": cpu, "s_per_epoch": wall / epochs}
    for E in eval_lengths:
        k = f"val{E}_loss"
        vals = np.array([c[k] for c in curve])
        e_min = int(np.nanargmin(vals)) + 1
        summary[f"{k}_at_best"] = float(vals[best - 1])  # the checkpoint the stage would keep
        summary[f"{k}_min"] = float(vals[e_min - 1])
        summary[f"{k}_min_epoch"] = e_min
    return summary, curve


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--project", type=Path, default=ROOT, help="project directory whose params.yaml, data/ are read")
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--lrs", type=float, nargs="+", default=[1e-3, 3e-3])
    ap.add_argument("--segments", type=int, nargs="+", default=[1, 5, 10])
    ap.add_argument("--schedule", choices=["constant", "cosine"], default="constant",
                    help="train.lr_schedule of every run")
    ap.add_argument("--budgets", type=int, nargs="+", default=None,
                    help="cosine: the epoch counts, one run each (default: 8 10 12 14 16 up to --epochs)")
    ap.add_argument("--eval-segments", type=int, nargs="+", default=[1, 10])
    ap.add_argument("--gmm", action="store_true", help="also the gmm variant")
    ap.add_argument("--datasets", nargs="+", default=None)
    ap.add_argument("--seed", type=int, default=None, help="train.seed (default: the project's)")
    ap.add_argument("--batch-size", type=int, default=None, help="train.batch_size (default: the project's)")
    ap.add_argument("--out", type=Path, default=ROOT / "reports", help="where the tables go")
    ap.add_argument("--from-csv", action="store_true", help="re-render the tables from --out's CSVs, no training")
    a = ap.parse_args()
    import layout
    from kiss_imu.config import load_params
    from kiss_imu.io.artifacts import write_text

    project = a.project.resolve()
    if a.from_csv:
        render(pd.read_csv(a.out / "learning_curve.csv"), pd.read_csv(a.out / "learning_curve_epochs.csv"), a, project)
        return
    layout.DATA, layout.REPORTS = project / "data", project / "reports"  # read-only here
    params = load_params(project / "params.yaml")
    over = {k: v for k, v in (("seed", a.seed), ("batch_size", a.batch_size)) if v is not None}
    if over:
        params = params.model_copy(update={"train": params.train.model_copy(update=over)})
    torch.set_num_threads(params.train.threads)
    datasets = a.datasets or list(params.dataset_names)
    variants = ["plain"] + (["gmm"] if a.gmm else [])
    rows, curves = [], []
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="learning_curve.") as tmp:
        layout.MODELS = Path(tmp)
        for dataset in datasets:
            for variant in variants:
                sets, p_stage = load_sets(params, dataset, variant, sorted(set(a.segments) | set(a.eval_segments)))
                for L, lr, n in [(L, lr, n) for L in a.segments for lr in a.lrs for n in run_lengths(a)]:
                    s, c = run_one(p_stage, dataset, lr, L, n, sets, a.eval_segments, Path(tmp), a.schedule)
                    s, c = {"variant": variant, **s}, [{"variant": variant, **r} for r in c]
                    rows.append(s)
                    curves += c
                    ev = ", ".join(f"val{E} {s[f'val{E}_loss_at_best']:.4g} (min {s[f'val{E}_loss_min']:.4g} "
                                   f"@{s[f'val{E}_loss_min_epoch']})" for E in a.eval_segments)
                    print(f"{dataset}/{variant} lr {lr:g} seg {L} {a.schedule} x{n}: best epoch {s['best_epoch']}, own val "
                          f"{s['best_val_loss']:.4g}; {ev}; {s['train_wall_s']:.0f} s "
                          f"({time.perf_counter() - t_start:.0f} s so far)", flush=True)
    df = pd.DataFrame(rows)
    ep = pd.DataFrame(curves)
    write_text(df.to_csv(index=False, lineterminator="\n", float_format="%.6g"), a.out / "learning_curve.csv")
    write_text(ep.to_csv(index=False, lineterminator="\n", float_format="%.6g"), a.out / "learning_curve_epochs.csv")
    render(df, ep, a, project, f"Total {time.perf_counter() - t_start:.0f} s. ")


def run_lengths(a) -> list[int]:
    """The epochs of each run: one run of --epochs under a constant lr (it holds every shorter run),
    one run per budget under a schedule."""
    if a.schedule == "constant":
        return [a.epochs]
    return sorted(set(a.budgets or [n for n in (8, 10, 12, 14, 16) if n <= a.epochs] or [a.epochs]))


RUN_KEY = ["dataset", "variant", "lr", "segment_intervals", "schedule", "run_epochs"]


def recipes(ep: pd.DataFrame, df: pd.DataFrame, budgets: list[int], eval_lengths: list[int]) -> pd.DataFrame:
    """Each (lr, segment_intervals, schedule, epochs = N): the checkpoint the train stage keeps with N epochs
    (lowest own validation loss among epochs 1..N; the first of equals), its fixed-protocol losses and its
    time. A constant-lr run gives every N up to its length; a scheduled run only its own."""
    out = []
    for key, g in ep.groupby(RUN_KEY, sort=False):
        g = g.sort_values("epoch")
        run = df.set_index(RUN_KEY).loc[key]
        schedule, run_epochs = key[4], int(key[5])
        for n in (budgets if schedule == "constant" else [run_epochs]):
            h = g[g["epoch"] <= n]
            if len(h) < n:
                continue
            kept = h.iloc[int(np.nanargmin(h["val_loss"].to_numpy()))]
            row = dict(zip(RUN_KEY[:5], key[:5]))
            row.update({"epochs": n, "kept_epoch": int(kept["epoch"])})
            row.update({f"val{E}_loss": float(kept[f"val{E}_loss"]) for E in eval_lengths})
            row.update({"adam_steps": int(h["adam_steps"].iloc[-1]), "train_s": float(run["s_per_epoch"]) * n})
            out.append(row)
    return pd.DataFrame(out)


def side_by_side(rec: pd.DataFrame, eval_lengths: list[int], models_per_dataset: int = 3) -> pd.DataFrame:
    """One row per recipe: every dataset's fixed-protocol losses, and the fit time of the default
    pipeline's models (`models_per_dataset` per dataset: plain, gmm, supervised train on the same
    samples, so each costs what plain does)."""
    key = ["variant", "lr", "segment_intervals", "schedule", "epochs"]
    wide = rec.pivot_table(index=key, columns="dataset", values=[f"val{E}_loss" for E in eval_lengths], sort=False)
    wide.columns = [f"{d}_{v}" for v, d in wide.columns]
    wide = wide[[f"{d}_val{E}_loss" for d in rec["dataset"].unique() for E in eval_lengths]]
    wide["models_fit_s"] = rec.groupby(key, sort=False)["train_s"].sum() * models_per_dataset
    return wide.reset_index()


def render(df: pd.DataFrame, ep: pd.DataFrame, a, project: Path, total: str = "") -> None:
    from kiss_imu.io.artifacts import write_text

    cols = ["dataset", "variant", "lr", "segment_intervals", "schedule", "run_epochs", "best_epoch", "best_val_loss"]
    for E in a.eval_segments:
        cols += [f"val{E}_loss_at_best", f"val{E}_loss_min", f"val{E}_loss_min_epoch"]
    cols += ["adam_steps", "train_wall_s", "s_per_epoch"]
    for d in (df, ep):  # CSVs written before the schedule option: constant lr, one run of --epochs
        if "schedule" not in d:
            d["schedule"], d["run_epochs"] = "constant", a.epochs
    rec = recipes(ep, df, sorted({n for n in (8, 10, 12, 14, 16, 20, 30, 40) if n <= a.epochs} | {a.epochs}),
                  a.eval_segments)
    md = [f"# Learning curves ({a.epochs} epochs, project {project})", "",
          df[cols].to_markdown(index=False, floatfmt=".4g"), "",
          "best_epoch / best_val_loss: the epoch the train stage would keep (lowest validation loss at the "
          "run's own segment length) and that loss; not comparable across segment lengths. "
          + " ".join(f"val{E}_loss_*: the same held-out edges cut into {E}-interval segments, the project's "
                     f"loss, at best_epoch (`_at_best`) and its minimum over epochs (and that epoch)."
                     for E in a.eval_segments)
          + " No ground truth is read. adam_steps: over all epochs; train_wall_s: fit() wall time without "
          "the extra validation protocols (shared machine, one torch thread).", "",
          "## Recipes: the checkpoint the train stage keeps with `epochs` = N", "",
          rec.to_markdown(index=False, floatfmt=".4g"), "",
          "kept_epoch: lowest own-length validation loss among epochs 1..N; train_s: N x the run's s_per_epoch "
          "(one model; data loading and process start-up not included).", "",
          "## Recipes side by side", "",
          side_by_side(rec, a.eval_segments).to_markdown(index=False, floatfmt=".4g"), "",
          "models_fit_s: 3 x the datasets' train_s summed, the fit time of the default pipeline's six models "
          "(plain, gmm and supervised train on the same samples).", "",
          f"{total}Reproduce: `.venv/bin/python benchmarks/learning_curve.py"
          f" --project {project} --epochs {a.epochs} --lrs {' '.join(f'{x:g}' for x in a.lrs)} --segments "
          f"{' '.join(map(str, a.segments))}{' --gmm' if a.gmm else ''}"
          f"{f' --schedule {a.schedule}' if a.schedule != 'constant' else ''}"
          f"{f' --budgets {chr(32).join(map(str, a.budgets))}' if a.budgets else ''}"
          f"{f' --seed {a.seed}' if a.seed is not None else ''}"
          f"{f' --batch-size {a.batch_size}' if a.batch_size is not None else ''}` "
          "(`--from-csv` re-renders these tables from the CSVs without training)"]
    text = "\n".join(md) + "\n"
    print(text)
    write_text(text, a.out / "learning_curve.md")
    write_text(rec.to_csv(index=False, lineterminator="\n", float_format="%.6g"), a.out / "learning_curve_recipes.csv")

if __name__ == "__main__":
    main()
