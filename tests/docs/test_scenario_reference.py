"""The generated scenario reference agrees with the parser, and notices when it does not."""

from __future__ import annotations

import numpy as np
import pytest

from masilc import scenario_reference as ref
from masilc.scenario import parse_scenario


def test_reference_describes_exactly_what_the_parser_accepts():
    assert ref.check() == []
    tables = ref.accepted_keys()
    # The probe finds the nested tables of the layout too.
    assert {"", "reference", "topology", "agents[]", "agents[].continuous", "noise", "identification",
            "safety"} <= set(tables)
    assert {"A", "B", "C", "dt", "method"} <= tables["agents[].continuous"]


def test_an_undescribed_or_refused_key_is_reported(monkeypatch):
    fields = dict(ref.FIELDS)
    del fields["noise.seed"]
    fields["noise.colour"] = ("string", "none", "a key the parser does not have")
    monkeypatch.setattr(ref, "FIELDS", fields)
    problems = ref.check()
    assert any("'seed' is accepted by the scenario parser but not described" in p for p in problems)
    assert any("'colour' is described" in p and "refuses it" in p for p in problems)
    with pytest.raises(RuntimeError, match="out of date"):
        ref.reference_rst()


def minimal(**extra):
    data = {"name": "m", "horizon": 4, "iterations": 2, "reference": {"values": [1, 2, 3, 4]},
            "topology": {"laplacian": [[0.0]], "pinning": [1.0]},
            "agents": [{"A": [[0.5, 0], [0, 0.2]], "b": [1, 0], "c": [1, 1]}]}
    data.update(extra)
    return parse_scenario(data)


def test_documented_defaults_are_the_parsers():
    sc = minimal()
    doc = {k: v[1] for k, v in ref.FIELDS.items()}
    assert doc["tolerance"] == "none" and sc.tolerance is None
    assert doc["description"] == '""' and sc.description == ""
    assert doc["noise.kind"] == '"none"' and sc.noise.params()["kind"] == "none"
    assert doc["noise.seed"].startswith("none") and sc.seed is None
    assert doc["identification.delta"] == "1.0" and np.all(sc.delta == 1.0)
    assert doc["identification.repeats"] == "1" and sc.repeats == 1
    assert doc["agents[].u0"] == "0" and np.all(sc.u0 == 0.0)
    assert doc["agents[].count"] == "1" and sc.n_agents == 1
    assert doc["agents[].x0"] == "zeros" and np.all(sc.agents[0].x0 == 0.0)
    assert doc["safety.input_limit"] == "none" and sc.safeguards.input_limit is None
    assert doc["safety.error_limit"] == "none" and sc.safeguards.error_limit is None
    cont = minimal(agents=[{"continuous": {"A": [[0.0]], "B": [1.0], "C": [1.0], "dt": 0.1}}])
    zoh = minimal(agents=[{"continuous": {"A": [[0.0]], "B": [1.0], "C": [1.0], "dt": 0.1, "method": "zoh"}}])
    assert doc["agents[].continuous.method"] == '"zoh"'
    np.testing.assert_array_equal(cont.agents[0].matrices(2)[1], zoh.agents[0].matrices(2)[1])
    required = sorted(k for k, v in ref.FIELDS.items() if v[1] == ref.REQUIRED and "." not in k)
    assert required == ["agents", "horizon", "iterations", "name", "reference", "topology"]
    for key in required:
        data = {"name": "m", "horizon": 4, "iterations": 2, "reference": {"values": [1, 2, 3, 4]},
                "topology": {"laplacian": [[0.0]], "pinning": [1.0]}, "agents": [{"A": [[0.5]], "b": [1], "c": [1]}]}
        del data[key]
        with pytest.raises(Exception, match=f"{key}: required key is missing"):
            parse_scenario(data)
