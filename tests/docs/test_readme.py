"""The README's Python examples run as written (hardware stood in for by the simulator)."""

import re
import warnings
from pathlib import Path

import numpy as np
import pytest

README = Path(__file__).resolve().parents[2] / "README.md"


def blocks():
    return re.findall(r"```python\n(.*?)```", README.read_text(), re.S)


def test_readme_python_examples(tmp_path, monkeypatch):
    if not README.exists():
        pytest.skip("README.md is not beside the tests")
    monkeypatch.chdir(tmp_path)
    api, own_plant, campaign, laws = blocks()[:4]
    ns = {}
    with warnings.catch_warnings():
        warnings.simplefilter("error")     # no convergence warning on these well-posed examples
        exec(api, ns)
    assert ns["history"].error_max[-1].max() < 0.1          # Example 2-like run, noise std 0.01
    assert (tmp_path / "run.npz").exists()
    sim = ns["plant"]
    ns["send_to_agents"] = lambda u: ns.__setitem__("_y", sim.run_trials(u[None])[0])
    ns["read_outputs"] = lambda: ns["_y"]
    exec(own_plant, ns)
    assert ns["history"].identification_trials == 5 * 81
    ns["run_on_hardware"] = lambda u: sim.run_trials(u[None])[0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        exec(campaign, ns)
    assert ns["history"].metadata["stop_reason"] == "completed"
    assert (tmp_path / "my-campaign" / "setup.masilc").exists()
    resumed = ns["masilc"].Campaign.resume("my-campaign")
    np.testing.assert_array_equal(resumed.history().inputs, ns["history"].inputs)
    ns["plant"] = sim
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        exec(laws, ns)
    assert ns["history"].metadata["law_params"]["schedule"]["kind"] == "decreasing"
    assert ns["history"].error_max[-1].max() < 0.1
