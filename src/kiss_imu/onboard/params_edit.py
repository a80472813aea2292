"""Append a sequence (and its dataset, if new) to params.yaml, keeping the user's text.

ruamel.yaml's round trip keeps comments, key order and number spelling; the indentation is
guessed from the file. The result must parse to exactly the old params plus the new entries,
and validate as a whole, before it replaces the file (atomically): a user's params.yaml is
never left half-edited or silently changed elsewhere.
"""

from __future__ import annotations

import copy
import difflib
import io
from pathlib import Path

import yaml
from ruamel.yaml import YAML
from ruamel.yaml.comments import CommentedMap, CommentedSeq
from ruamel.yaml.util import load_yaml_guess_indent

from kiss_imu.config.dataset import DatasetParams
from kiss_imu.config.params import validate_params
from kiss_imu.errors import ParamsError
from kiss_imu.io.artifacts import write_text


def _yaml(mapping_indent: int = 2, seq_indent: int = 2, offset: int = 0) -> YAML:
    y = YAML()
    y.preserve_quotes = True
    y.width = 4096
    y.indent(mapping=mapping_indent, sequence=seq_indent, offset=offset)
    # Round-trip writes a null as an empty value; params.yaml spells it `null` (composed by PyYAML).
    y.representer.add_representer(type(None), lambda r, _: r.represent_scalar("tag:yaml.org,2002:null", "null"))
    y.representer.add_representer(float, _represent_float)
    return y


def _represent_float(representer, value: float):
    """New floats as PyYAML reads them back (YAML 1.1 needs a dot: 2.0e-05, not 2e-05, else a string)."""
    if value != value or value in (float("inf"), float("-inf")):
        text = {True: ".nan"}.get(value != value) or (".inf" if value > 0 else "-.inf")
    else:
        text = repr(value).lower()
        if "e" in text and "." not in text.split("e")[0]:
            mantissa, exp = text.split("e")
            text = f"{mantissa}.0e{exp}"
    return representer.represent_scalar("tag:yaml.org,2002:float", text)


def to_commented(value, notes: dict[str, str] | None = None, prefix: str = ""):
    """Plain data -> ruamel nodes: short number lists in flow style, `notes` as end-of-line comments."""
    if isinstance(value, dict):
        m = CommentedMap()
        for k, v in value.items():
            m[k] = to_commented(v, notes, f"{prefix}{k}.")
            note = (notes or {}).get(f"{prefix}{k}")
            if note:
                m.yaml_add_eol_comment(note, k)
        return m
    if isinstance(value, list):
        s = CommentedSeq(to_commented(v) for v in value)
        if all(isinstance(v, (int, float, str, bool)) for v in value):
            s.fa.set_flow_style()
        return s
    return value


def render_entry(key: str, entry: dict, notes: dict[str, str]) -> str:
    """The `sequences.<key>` block exactly as `append` writes it (for `kiss-imu inspect`)."""
    out = io.StringIO()
    _yaml().dump({"sequences": to_commented({key: entry}, {f"{key}.{k}": v for k, v in notes.items()})}, out)
    return out.getvalue()


def append(params_path: Path, key: str, entry: dict, notes: dict[str, str],
           dataset: dict | None = None) -> tuple[str, int]:
    """Add sequences.<key> (and datasets.<entry.dataset> = `dataset`, if given); return (new text, lines changed)."""
    params_path = Path(params_path)
    if not params_path.exists():
        raise ParamsError(f"{params_path} does not exist; compose one with `kiss-imu params`")
    text = params_path.read_text()
    before = yaml.safe_load(text)
    validate_params(before, str(params_path))  # never build on a file that is already broken
    name = entry["dataset"]
    if key in before["sequences"]:
        raise ParamsError(f"{params_path}: sequences.{key} already exists; name the new one with --key KEY")
    if dataset is None and name not in before["datasets"]:
        raise ParamsError(f"{params_path}: datasets.{name} does not exist; a new dataset needs its IMU's noise "
                          "model: give --imu-noise-like DATASET_OR_PRESET or --imu-noise (6 numbers)")
    if dataset is not None and name in before["datasets"]:
        raise ParamsError(f"{params_path}: datasets.{name} already exists; drop --imu-noise/--imu-noise-like "
                          "or choose a new --dataset")

    _, indent, block_seq_indent = load_yaml_guess_indent(text)
    y = _yaml(indent or 2, (indent or 2) + (block_seq_indent or 0), block_seq_indent or 0)
    doc = y.load(text)
    doc["sequences"][key] = to_commented(entry, notes)
    expected = copy.deepcopy(before)
    expected["sequences"][key] = entry
    if dataset is not None:
        doc["datasets"][name] = to_commented(dataset)
        doc["dataset_names"].append(name)
        expected["datasets"][name] = dataset
        expected["dataset_names"].append(name)
    out = io.StringIO()
    y.dump(doc, out)
    new_text = out.getvalue()
    after = yaml.safe_load(new_text)
    if after != expected:  # the round trip changed something besides the additions
        raise ParamsError(f"{params_path}: appending sequences.{key} would change other values (a YAML "
                          "construct the round trip does not keep); add the entry by hand (kiss-imu inspect "
                          "prints it)")
    validate_params(after, f"{params_path} with sequences.{key} added")
    old_lines = text.splitlines()
    ops = difflib.SequenceMatcher(None, old_lines, new_text.splitlines(), autojunk=False).get_opcodes()
    # Lines of the user's that changed, besides the dataset_names list a new dataset extends.
    changed = sum(1 for tag, i0, i1, _, _ in ops if tag in ("replace", "delete") for line in old_lines[i0:i1]
                  if not (dataset is not None and line.startswith("dataset_names")))
    write_text(new_text, params_path)
    return new_text, changed


def dataset_entry(platform: str, description: str, imu_noise: dict) -> dict:
    """A new datasets.<name> mapping, validated."""
    d = {"platform": platform, "description": description, "imu_noise": dict(imu_noise)}
    try:
        DatasetParams.model_validate(d)
    except Exception as exc:
        raise ParamsError(f"new dataset: {exc}") from None
    return d
