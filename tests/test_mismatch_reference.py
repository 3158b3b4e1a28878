"""A printer's reference (diwbench.mismatch.reference): the simulator calibrated to prints believed
nominal, then a print explained against that calibration: the fit starts from it, the named
effect is the print's change from it, the fitted task holds both; and the reference's errors."""

import numpy as np
import pytest

from diwbench.mismatch.fit import Model
from diwbench.mismatch.reference import check_reference, relative_to


def test_a_model_starts_from_the_base_and_probes_as_far_from_it():
    m = Model(("evaporation",), {"evaporation_per_s": 0.03})
    assert m.off.tolist() == [0.03] and np.allclose(m.probe, [0.05])  # the library's step 0.02 from off 0
    s = Model(("spreading",), {"spreading_factor": 2.0})
    assert np.allclose(s.probe, [10.0])  # a log parameter: the same factor (5) from the base
    high = Model(("flow_gain",), {"flow_gain": 2.9})
    assert np.allclose(high.probe, [2.75])  # 2.9 + 0.15 is past the bound (3.0): the step the other way
    assert Model(("flow_gain",)).off.tolist() == [1.0] and Model(("flow_gain",), {"evaporation_per_s": 0.1}).probe == 1.15


def test_fitted_values_become_the_change_from_the_reference():
    params = {"flow_gain": 1.32, "evaporation_per_s": 0.05, "pressure_lag_s": 0.8}
    ci = {"flow_gain": 0.022, "evaporation_per_s": 0.01, "pressure_lag_s": 0.1}
    change, change_ci = relative_to(params, ci, {"flow_gain": 1.1, "evaporation_per_s": 0.02})
    assert change == pytest.approx({"flow_gain": 1.2, "evaporation_per_s": 0.03, "pressure_lag_s": 0.8})
    assert change_ci == pytest.approx({"flow_gain": 0.02, "evaporation_per_s": 0.01, "pressure_lag_s": 0.1})


def test_a_reference_of_another_task_or_shape_is_refused():
    ref = {"task": "Outline-Tiny-v0", "effects": {}, "floor_factor": 3.0, "recordings": ["a.mcap"]}
    assert check_reference(ref, "Outline-Tiny-v0") is ref
    with pytest.raises(ValueError, match="Outline-Tiny-v0.*a.mcap.*Infill-Tiny-v0"):
        check_reference(ref, "Infill-Tiny-v0")
    with pytest.raises(ValueError, match="calibrate"):
        check_reference(["a.mcap"], "Outline-Tiny-v0")
    with pytest.raises(ValueError, match="unknown effect parameters"):
        check_reference({**ref, "effects": {"glue": 1.0}}, "Outline-Tiny-v0")


@pytest.mark.slow
def test_a_print_is_explained_as_its_change_from_the_reference(tmp_path):
    """The printer's flow runs 20% high on every print: a reference print shows it, and a print
    with a pressure build-up as well is named pressure_lag alone, with its time; the fitted task
    holds the printer's gain and the lag."""
    from diwbench.mismatch import explain_mismatch
    from diwbench.mismatch.known import write_known_log
    from diwbench.mismatch.reference import calibrate
    from diwbench.mismatch.report import fitted_task
    from diwbench.recording import read_print_log

    task, effects = "Infill-Tiny-v0", ["flow_gain", "pressure_lag"]
    write_known_log(task, {"flow_gain": 1.2}, tmp_path / "ref.mcap", slice_index=1)
    write_known_log(task, {"flow_gain": 1.2, "pressure_lag_s": 0.8}, tmp_path / "print.mcap", slice_index=0)
    ref = calibrate([read_print_log(tmp_path / "ref.mcap")], effects=effects)
    assert ref["model"] == "flow_gain" and ref["effects"]["flow_gain"] == pytest.approx(1.2, rel=0.05), ref
    assert 2.0 <= ref["floor_factor"] < 10.0, ref  # a simulated reference: the simulator matches it to chance
    out = explain_mismatch([read_print_log(tmp_path / "print.mcap")], effects=effects, reference=ref, pairs=0)
    assert out["verdict"] == "named" and out["named"] == ["pressure_lag"], out["candidates"]
    m = out["model"]
    assert m["relative_to_reference"] and m["params"]["pressure_lag_s"] == pytest.approx(0.8, rel=0.15), m
    _, spec = fitted_task(out)
    assert spec["effects"]["flow_gain"] == pytest.approx(1.2, rel=0.05) and "pressure_lag_s" in spec["effects"]
    with pytest.raises(ValueError, match="same task"):
        explain_mismatch([read_print_log(tmp_path / "print.mcap")], reference={**ref, "task": "Outline-Tiny-v0"})
