"""params.yaml validation: every bad key is named with its value and what was expected."""

import copy

import pytest
import yaml

from kiss_imu.config import load_params, validate_params
from kiss_imu.errors import ParamsError


def _minimal():
    seq = {"dataset": "d", "role": "train", "root": "data/raw/s", "bag": "recording",
           "lidar": {"topic": "/points"}, "imu": {"topic": "/imu"}}
    return {"sequences": {"s1": seq, "s2": dict(seq, role="test")},
            "datasets": {"d": {"platform": "wheeled"}}, "dataset_names": ["d"]}


def test_minimal_params_validate_with_defaults():
    p = validate_params(_minimal())
    assert p.sequences_of("d") == ["s1", "s2"]
    assert p.sequences_of("d", "test") == ["s2"]
    assert p.sequences["s1"].lidar.topic == "/points"


@pytest.mark.parametrize("mutate, expect", [
    (lambda d: d["sequences"]["s1"].update(role="seen"), "sequences.s1.role = 'seen'"),
    (lambda d: d["sequences"]["s1"].update(colour="red"), "sequences.s1.colour: unknown key"),
    (lambda d: d["sequences"]["s1"].pop("lidar"), "sequences.s1.lidar: required key is missing"),
    (lambda d: d["sequences"]["s1"]["imu"].update(gap_warn_s=-1), "sequences.s1.imu.gap_warn_s = -1"),
    (lambda d: d["sequences"]["s1"].update(dataset="nope"), "sequences.s1.dataset = 'nope'"),
    (lambda d: d.update(dataset_names=["d", "e"]), "dataset_names = ['d', 'e']"),
    (lambda d: d["sequences"].update({"bad key": d["sequences"]["s1"]}), "key 'bad key'"),
    (lambda d: d["sequences"]["s1"].update(role="test"), "datasets.d: expected at least one sequence with role 'train'"),
    (lambda d: d.update(variants=["baseline", "magic"]), "variants: 'magic' is not one of"),
    (lambda d: d.update(train={"gravity": 9.80665}), "train.gravity = 9.80665 and pgo.gravity = 9.81: expected"),
])
def test_bad_values_are_named(mutate, expect):
    d = copy.deepcopy(_minimal())
    mutate(d)
    with pytest.raises(ParamsError) as err:
        validate_params(d, source="p.yaml")
    assert expect in str(err.value)
    assert str(err.value).startswith("p.yaml")


def test_load_params_errors_name_the_file(tmp_path):
    with pytest.raises(ParamsError, match="does not exist"):
        load_params(tmp_path / "params.yaml")
    bad = tmp_path / "params.yaml"
    bad.write_text("sequences: [1, 2\n")
    with pytest.raises(ParamsError, match="not valid YAML"):
        load_params(bad)
    bad.write_text(yaml.safe_dump(_minimal()))
    assert load_params(bad).dataset_names == ["d"]


def test_lidar_only_is_a_variant_first_by_default_and_in_ttest_pairs():
    from kiss_imu.config.evaluate import ReportParams
    d = copy.deepcopy(_minimal())
    p = validate_params(d)
    assert p.variants[0] == "lidar_only"
    assert ("lidar_only", "baseline") in p.report.ttest_pairs and ("lidar_only", "full") in p.report.ttest_pairs
    d["variants"] = ["lidar_only", "full"]
    assert validate_params(d).variants == ["lidar_only", "full"]
    assert ReportParams(ttest_pairs=[("lidar_only", "gmm")]).ttest_pairs == [("lidar_only", "gmm")]


def test_labels_source_defaults_to_pgo_and_rejects_unknown_sources():
    assert validate_params(_minimal()).labels.source == "pgo"  # measured (docs/training.md)
    for ok in ("select", "icp"):
        assert validate_params(dict(_minimal(), labels={"source": ok})).labels.source == ok
    with pytest.raises(ParamsError) as err:
        validate_params(dict(_minimal(), labels={"source": "truth"}))
    msg = str(err.value)
    assert "labels.source = 'truth'" in msg
    assert all(f"'{s}'" in msg for s in ("select", "pgo", "icp")), msg


@pytest.mark.parametrize("key, value, new_place", [
    ("selection_z", 2.0, "labels.selection_z"), ("deskew_overlap", True, "labels.deskew_overlap"),
    ("learned_bias_prior_scale", 1.0, "train.learned_bias_prior_scale")])
def test_keys_moved_out_of_pgo_are_named_with_their_new_place(key, value, new_place):
    """A params.yaml written before these keys left `pgo` (so that the pgo and refine stages no longer
    rerun for them) fails naming where each one went, not with a bare unknown-key error."""
    with pytest.raises(ParamsError) as err:
        validate_params(dict(_minimal(), pgo={key: value}), source="p.yaml")
    assert f"pgo.{key} has moved to {new_place}" in str(err.value)
    section, name = new_place.split(".")
    p = validate_params(dict(_minimal(), **{section: {name: value}}))
    assert getattr(getattr(p, section), name) == value


def test_choices_spelled_in_the_config_match_the_layers_that_act_on_them():
    """The config layer imports no solver code, so a choice list lives twice: the `Literal` that
    validates params.yaml and the tuple the graph or IMU code checks. A name added to one alone would
    pass validation and fail inside a stage (or the reverse)."""
    from typing import get_args

    from kiss_imu.config.pgo import PgoParams
    from kiss_imu.graph.variance import ROTATION_GROUPS
    from kiss_imu.imu import INTEGRATIONS

    fields = PgoParams.model_fields
    assert get_args(fields["icp_rotation_groups"].annotation) == ROTATION_GROUPS
    assert get_args(fields["integration"].annotation) == INTEGRATIONS
