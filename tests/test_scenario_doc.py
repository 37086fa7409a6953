"""docs/scenario.md is generated from the schema (issue 15): a key added to the scenario, gain,
transmission or sweep schema without its doc line fails here, and so does a stale page."""

from __future__ import annotations

import dataclasses

from cdm_arm import scenario_doc
from cdm_arm.experiment.scenario import scenario_from_mapping
from cdm_arm.simulation.result import DEFAULT_CONVERGENCE_THRESHOLD

FIX = "add its doc line in cdm_arm/scenario_doc.py, then python -m cdm_arm.scenario_doc --write"


def test_every_schema_key_has_its_doc_line() -> None:
    assert scenario_doc.missing_docs() == [], FIX
    assert scenario_doc.stale_docs() == [], "remove these doc lines from cdm_arm/scenario_doc.py"


def test_the_page_is_the_generated_one() -> None:
    text = scenario_doc.render()
    assert scenario_doc.DOC_PATH.read_text(encoding="utf-8") == text, (
        "docs/scenario.md is stale: python -m cdm_arm.scenario_doc --write")
    assert "**undocumented**" not in text
    for key in scenario_doc.schema_keys():  # every key on the page
        assert f"`{key.rsplit('.', 1)[-1]}`" in text, key
    for ctrl, gains in scenario_doc.gain_keys().items():
        assert f"### `{ctrl}`" in text
        for gain in gains:
            assert f"| `{gain}` |" in text, (ctrl, gain)


def test_documented_defaults_are_the_parsers() -> None:
    """The defaults the page states for the top-level numbers are those a minimal scenario
    gets."""
    sc = scenario_from_mapping({"name": "x", "arm": "ur5", "duration": 1.0,
                                "trajectory": {"t1": 0.5, "q0": 0.0, "q1": 0.1}})
    doc = scenario_doc.DOC
    assert float(doc["control_period"][1]) == sc.control_period
    assert float(doc["convergence_threshold"][1]) == sc.convergence_threshold \
        == DEFAULT_CONVERGENCE_THRESHOLD
    assert int(doc["record_every"][1]) == sc.record_every
    assert doc["report.paper_claims"][1] == str(sc.paper_claims).lower()


def test_a_new_key_without_doc_line_is_caught(monkeypatch) -> None:
    from cdm_arm.experiment import schema

    monkeypatch.setitem(schema._FAULTS, "backlash", ("number", False))  # noqa: SLF001
    assert scenario_doc.missing_docs() == ["faults.backlash"]
    from cdm_arm.control import CONTROLLERS

    cls = CONTROLLERS["tdc"]

    @dataclasses.dataclass(frozen=True)
    class MoreGains(cls.gains_class):  # type: ignore[misc, name-defined]
        Ki: float = 0.0

    monkeypatch.setitem(CONTROLLERS, "tdc", type("TdcMore", (cls,), {"gains_class": MoreGains}))
    assert scenario_doc.missing_docs() == ["faults.backlash", "controllers.tdc.Ki"]
