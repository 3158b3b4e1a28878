"""Fixed substep count with per-env dt against a fine fixed-dt reference.

Every move takes `substeps` substeps, so under vmap each env's dt is its own move's duration /
substeps. Printing at 0.3 mm/s makes the 0.315 mm moves last ~1.05 s: dt = 66 ms at the default
16 substeps, against 11 ms for the 96-substep reference. docs/architecture.md records the
figures; this test bounds them.
"""

import numpy as np
import pytest

from diwbench.sim.measure import bead_widths
from tests.sim_helpers import print_line, small_sim


@pytest.mark.slow
@pytest.mark.parametrize("feed", [0.3])
def test_default_substeps_match_fine_reference(feed):
    out = {}
    for k in (16, 96):
        sim = small_sim(substeps=k)
        st = print_line(sim, (1.5, 3.0), (3.5, 3.0), feed, 0.12 * feed, settle_s=0.64)
        dep = np.asarray(sim.deposit(st))
        w = bead_widths(dep, sim.config.cell_mm, (1.5, 3.0), (3.5, 3.0), margin_mm=0.5).mean()
        out[k] = (dep, w, float(st.time), float(sim.volumes(st)["deposited_volume_mm3"]))
    (d16, w16, t16, v16), (d96, w96, t96, v96) = out[16], out[96]
    assert t16 == pytest.approx(t96, rel=1e-5)  # the gantry's motion is exact for any dt
    assert v16 == pytest.approx(v96, rel=1e-5)  # emission carries its fraction: same volume
    assert abs(w16 - w96) <= 0.05 * w96, (w16, w96)
    rel_l1 = np.abs(d16 - d96).sum() / np.abs(d96).sum()
    assert rel_l1 < 0.25, rel_l1
