"""The JSON Schemas in schemas/json validate every golden vector's JSON meaning, and reject near misses."""

from __future__ import annotations

import copy
import json
import pathlib

import pytest
from jsonschema import Draft202012Validator
from referencing import Registry, Resource

ROOT = pathlib.Path(__file__).resolve().parents[2] / "schemas"
SCHEMAS = {p.name: json.loads(p.read_text()) for p in (ROOT / "json").glob("*.schema.json")}
REGISTRY = Registry().with_resources([(s["$id"], Resource.from_contents(s)) for s in SCHEMAS.values()])
INDEX = json.loads((ROOT / "golden" / "index.json").read_text())


def validator(kind: str) -> Draft202012Validator:
    return Draft202012Validator(SCHEMAS[f"{kind}.schema.json"], registry=REGISTRY)


def meaning(name: str):
    return json.loads((ROOT / "golden" / f"{name}.json").read_text())


def test_one_schema_per_message_type_plus_common_and_constraints():
    assert set(SCHEMAS) == {f"{kind}.schema.json" for kind in INDEX.values()} | {
        "common.schema.json",
        "constraints.schema.json",
    }


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_schemas_are_valid_draft_2020_12(name):
    Draft202012Validator.check_schema(SCHEMAS[name])


@pytest.mark.parametrize("name", sorted(INDEX))
def test_golden_meaning_validates(name):
    errors = [e.message for e in validator(INDEX[name]).iter_errors(meaning(name))]
    assert errors == []


def _broken(name: str, edit) -> object:
    doc = copy.deepcopy(meaning(name))
    edit(doc)
    return doc


NEAR_MISSES = [
    ("step_request", lambda d: d.pop("lease")),
    ("step_request", lambda d: d.update(v=2)),
    ("step_request", lambda d: d["action"].update(dtype="float16")),
    ("acquire_request", lambda d: d.update(client="has space")),
    ("reset_request", lambda d: d.update(seed=2**64)),
    ("reset_reply", lambda d: d.update(t=1)),
    ("step_reply_final", lambda d: d["info"].pop("termination")),
    ("step_reply", lambda d: d["info"].pop("is_success")),
    ("status_busy", lambda d: d.update(boot="not-hex")),
    ("render_reply", lambda d: d["frame"].update(shape=[2, 2, 4])),
    ("spec_dict_box_constraints", lambda d: d["observation_space"].update(type="graph")),
    ("spec_dict_box_constraints", lambda d: d["constraints"][0].pop("action_integrates")),
    ("spec_dict_box_constraints", lambda d: d["constraints"][1]["chain"][1].update(axis=None)),
    ("spec_dict_box_constraints", lambda d: d["constraints"][1].update(hard_upper=None)),
    ("spec_dict_box_constraints", lambda d: d["constraints"][1].pop("hard_lower")),
    ("spec_dict_box_constraints", lambda d: d["constraints"][1].update(hard_lower=[0.35, -0.8])),
    ("spec_tuple_discrete_multi", lambda d: d["observation_space"]["spaces"][0].update(n=0)),
    ("step_batch_reply", lambda d: d["results"][1].update(reply=d["results"][0]["reply"])),
    ("error_internal", lambda d: d.pop("message")),
]


def test_an_ee_box_without_a_hard_envelope_validates():
    spec = _broken("spec_dict_box_constraints", lambda d: d["constraints"][1].update(hard_lower=None, hard_upper=None))
    assert validator("EnvSpec").is_valid(spec)
    del spec["constraints"][1]["hard_lower"], spec["constraints"][1]["hard_upper"]
    assert validator("EnvSpec").is_valid(spec)


@pytest.mark.parametrize(("name", "edit"), NEAR_MISSES)
def test_near_misses_are_rejected(name, edit):
    assert not validator(INDEX[name]).is_valid(_broken(name, edit))
