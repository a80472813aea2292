"""Stage extract@<seq>: a recording -> imu, scans, points, gt, extract.json (docs/extraction.md)."""

from __future__ import annotations

import _stage  # first: it pins the numeric libraries' CPU paths before they load

from tqdm import tqdm

import layout
from kiss_imu.config import Params
from kiss_imu.io.extract import extract_sequence


def main(params: Params, argv: list[str]) -> None:
    key = _stage.one_key(argv, params.sequences, "sequences")
    seq = params.sequences[key]
    with tqdm(desc=f"extract {key}", unit="msg", disable=None) as bar:
        def progress(done: int, total: int) -> None:
            bar.total = total
            bar.update(done - bar.n)

        extract_sequence(layout.recording_path(params, key), seq, layout.extract_dir(params, key),
                         root=(layout.ROOT / seq.root).resolve(), key=key, progress=progress)


if __name__ == "__main__":
    _stage.run(main)
