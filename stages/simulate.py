"""Stage simulate@<seq>: write data/raw/<seq>/ (bag, gt.tum, truth.parquet, sim.json) atomically."""

from __future__ import annotations

import _stage  # first: it pins the numeric libraries' CPU paths before they load

import layout
from tqdm import tqdm

from kiss_imu.io.artifacts import atomic_dir
from kiss_imu.sim.simulate import write_sequence


def main(params, argv):
    key = _stage.one_key(argv, params.simulation.sequences, "simulation.sequences")
    with tqdm(desc=f"simulate {key}", unit="sweep") as bar:
        def progress(done, total):
            bar.total = total
            bar.update(done - bar.n)

        with atomic_dir(layout.raw_dir(key)) as tmp:
            write_sequence(params.simulation, key, tmp, progress)


if __name__ == "__main__":
    _stage.run(main)
