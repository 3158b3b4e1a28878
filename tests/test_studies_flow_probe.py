"""The flow probe (studies/flow_probe.py): how well the view shows the flow factor, per lag."""

import json
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diwbench.envs.bead_profile import profile_distances_mm
from diwbench.envs.observation import PIXELS_KEY, VIEW_MM, VIEW_PIXELS, view_offsets_mm
from studies import flow_probe
from tests.route_helpers import polyline_route


def _ar1(rng, n, t, phi):
    """(n, t) log factors of a unit-variance AR(1) with coefficient phi."""
    x = np.zeros((n, t))
    x[:, 0] = rng.standard_normal(n)
    for k in range(1, t):
        x[:, k] = phi * x[:, k - 1] + np.sqrt(1 - phi**2) * rng.standard_normal(n)
    return x


def test_ridge_r2_is_one_for_a_linear_law_and_near_zero_for_noise():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((400, 3))
    y = x @ [1.0, -2.0, 0.5] + 3.0
    assert flow_probe.ridge_r2(x[:200], y[:200], x[200:], y[200:], ridge=0.0) == pytest.approx(1.0, abs=1e-9)
    noise = rng.standard_normal(400)
    assert abs(flow_probe.ridge_r2(x[:200], noise[:200], x[200:], noise[200:])) < 0.05
    with pytest.raises(ValueError, match="expected x"):
        flow_probe.ridge_r2(x[:200], y[:100], x[200:], y[200:])


def test_probe_recovers_the_lags_a_synthetic_view_shows_and_the_readers_of_an_ar1():
    """Columns that show the log factor 1..4 steps back exactly: the view gives R^2 1 at lags
    1-4, at lag 0 what the best 1-step-late reader gives (phi^2 for an AR(1)), so its worth is 1
    step of delay; a reader K steps late of an AR(1) explains phi^(2K)."""
    rng = np.random.default_rng(1)
    phi, n, t = 0.8, 8, 600
    logf = _ar1(rng, n, t, phi)
    widths = np.zeros((n, t, 4))
    for c in range(4):  # view after step s: column c holds log f[s - c] (lag c + 1 from the coming step)
        widths[:, c:, c] = logf[:, : t - c]
    r = flow_probe.probe(widths, np.exp(logf), np.full(n, t), max_lag=6, history=3, ridge=1e-9)
    np.testing.assert_allclose(r["view_r2"][1:5], 1.0, atol=1e-6)
    assert r["view_r2"][0] == pytest.approx(phi**2, abs=0.05)
    np.testing.assert_allclose(r["reader_r2"], phi ** (2 * np.arange(1, 7)), atol=0.05)
    assert r["equivalent_delay_steps"] == pytest.approx(1.0, abs=0.3) and not r["equivalent_delay_is_lower_bound"]
    assert r["n_train"] + r["n_test"] == n * (t - 1 - (6 + 3 - 2)) and r["n_features"] == 4
    # with 3 views of memory a single column shows lags 1, 2 and 3
    r3 = flow_probe.probe(widths[..., :1], np.exp(logf), np.full(n, t), max_lag=6, history=3, ridge=1e-9, frames=3)
    np.testing.assert_allclose(r3["view_r2"][1:4], 1.0, atol=1e-6)
    assert r3["view_r2"][4] < 0.9 and r3["n_features"] == 3 and r3["frames"] == 3


def test_heading_change_spans_the_moves_behind_each_step():
    # 10 moves along +x, then 10 along +y: a quarter turn shows once the window reaches across it
    moves = np.array([[1.0, 0.0]] * 10 + [[0.0, 1.0]] * 10)
    xyz = np.concatenate([np.cumsum(moves, axis=0), np.zeros((20, 1))], axis=1)[None]
    turn = flow_probe.heading_change(xyz, steps_back=3)
    assert turn.shape == (1, 20)
    np.testing.assert_allclose(turn[0, :10], 0.0, atol=1e-12)  # positions 0-9: straight moves only
    np.testing.assert_allclose(turn[0, 10:13], np.pi / 2)  # the window holds moves of both directions
    np.testing.assert_allclose(turn[0, 13:], 0.0, atol=1e-12)
    with pytest.raises(ValueError, match="nozzle_xyz must be"):
        flow_probe.heading_change(xyz[..., :2])


def test_probe_fits_straight_and_turning_views_apart():
    """Where the path runs straight the synthetic view shows the lagged factors, where it turns
    only noise: the straight fit recovers them, the turning one finds nothing."""
    rng = np.random.default_rng(3)
    n, t = 8, 600
    logf = _ar1(rng, n, t, 0.8)
    turn = np.where((np.arange(t) // 50) % 2 == 0, 0.0, 1.0)[None].repeat(n, axis=0)
    widths = rng.standard_normal((n, t, 2))
    for c in range(2):
        widths[:, c:, c] = np.where(turn[:, c:] == 0, logf[:, : t - c], widths[:, c:, c])
    r = flow_probe.probe(widths, np.exp(logf), np.full(n, t), max_lag=2, history=2, ridge=1e-9, turn_rad=turn)
    np.testing.assert_allclose(r["straight"]["view_r2"][1:3], 1.0, atol=1e-6)
    assert max(r["turning"]["view_r2"]) < 0.05
    assert r["straight"]["n_train"] + r["turning"]["n_train"] == r["n_train"]
    with pytest.raises(ValueError, match="turn_rad must be"):
        flow_probe.probe(widths, np.exp(logf), np.full(n, t), turn_rad=turn[:, :10])


def test_probe_skips_steps_without_flow_and_after_the_print():
    rng = np.random.default_rng(2)
    f = np.exp(_ar1(rng, 4, 100, 0.9))
    f[0, 50] = 0.0  # no flow: no sample reads it
    r_all = flow_probe.probe(rng.standard_normal((4, 100, 2)), f, np.array([100, 100, 60, 100]), max_lag=2, history=2)
    # usable t + 1 run from max_lag + history - 1 = 3 to steps - 1; print 0 loses the 4 samples reading step 50
    assert r_all["n_train"] + r_all["n_test"] == (97 - 4) + 97 + 57 + 97


def test_probe_rejects_bad_input_by_name():
    w, f, n = np.zeros((2, 50, 3)), np.ones((2, 50)), np.array([50, 50])
    with pytest.raises(ValueError, match="widths must be"):
        flow_probe.probe(w[0], f, n)
    with pytest.raises(ValueError, match="max_lag must be an integer"):
        flow_probe.probe(w, f, n, max_lag=0)
    with pytest.raises(ValueError, match="frames must be an integer"):
        flow_probe.probe(w, f, n, frames=0)
    with pytest.raises(ValueError, match="history must be an integer"):
        flow_probe.probe(w, f, n, history=1.5)
    with pytest.raises(ValueError, match="at least 2 prints"):
        flow_probe.probe(w[:1], f[:1], n[:1])
    with pytest.raises(ValueError, match="too few usable steps"):
        flow_probe.probe(w, f, np.array([5, 5]), max_lag=4, history=4)
    with pytest.raises(ValueError, match="band_mm must be"):
        flow_probe.rear_columns_mask(0.0)


def test_column_profile_measures_a_bead_behind_the_nozzle():
    """A view with a 0.5 mm band of deposit along the path: each rear column reads the band's
    width (to a pixel); in a height view at half scale, "area" reads width x height and
    "width" thresholds at the coverage height first."""
    _, v = view_offsets_mm(VIEW_MM, VIEW_PIXELS)
    view = np.zeros((1, VIEW_PIXELS, VIEW_PIXELS, 3), np.float32)
    view[0, np.abs(v[:, 0]) <= 0.25, :, 0] = 1.0
    cover = types.SimpleNamespace(task="outline", deposit_view="coverage")
    state = types.SimpleNamespace(obs={PIXELS_KEY: jnp.asarray(view)})
    w = np.asarray(flow_probe.column_profile(cover)(state))
    rows, cols = flow_probe.rear_columns_mask()
    assert w.shape == (1, len(cols)) and cols.max() < VIEW_PIXELS // 2
    np.testing.assert_allclose(w, 0.5, atol=VIEW_MM / VIEW_PIXELS)
    height = types.SimpleNamespace(task="outline", deposit_view="height", height_scale_mm=0.4,
                                   coverage_threshold_mm=0.05)
    state = types.SimpleNamespace(obs={PIXELS_KEY: jnp.asarray(view * 0.5)})  # 0.2 mm high
    area = np.asarray(flow_probe.column_profile(height, measure="area")(state))
    np.testing.assert_allclose(area, 0.5 * 0.2, atol=0.2 * VIEW_MM / VIEW_PIXELS)
    np.testing.assert_allclose(np.asarray(flow_probe.column_profile(height)(state)), w)
    with pytest.raises(ValueError, match="needs a height view"):
        flow_probe.column_profile(cover, measure="area")
    with pytest.raises(ValueError, match="measure must be one of"):
        flow_probe.column_profile(cover, measure="volume")


@pytest.mark.slow
def test_cli_probes_a_tiny_task_and_names_bad_tasks(tmp_path, capsys):
    out, png = tmp_path / "probe.json", tmp_path / "probe.png"
    rc = flow_probe.main(["--task", "Outline-Tiny-Noisy-v0", "--split", "all", "--slices", "2", "--max-lag", "3",
                          "--history", "2", "--along", "path", "--no-progress", "--json", str(out), "--png", str(png)])
    assert rc == 0
    r = json.loads(out.read_text())
    assert len(r["view_r2"]) == 4 and len(r["reader_r2"]) == 3 and r["n_slices"] == 2
    assert all(np.isfinite(r["view_r2"])) and all(v <= 1.0 for v in r["view_r2"] + r["reader_r2"])
    assert 0.0 <= r["equivalent_delay_steps"] <= 3.0 and png.stat().st_size > 3_000
    assert {"straight", "turning"} <= set(r) and "worth a reader" in capsys.readouterr().err
    assert r["along"] == "path"  # (the column read-out's own test is above; the CLI runs one print)
    assert flow_probe.main(["--task", "Infill-Tiny-v0", "--env", "noise=1", "--slices", "2", "--no-progress"]) == 2
    assert "outline tasks only" in capsys.readouterr().err


def _l_route():
    """One route (B = 1): (0, 0) -> (2, 0) -> (2, 2), mm."""
    return jax.tree_util.tree_map(lambda x: x[None], polyline_route([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]]))


@pytest.mark.slow
def test_path_profile_follows_the_bead_around_a_corner_that_the_columns_lose():
    """The nozzle 1 mm past the corner of an L, heading +y, a 0.5 mm bead laid along the
    whole L: read across the path, the distances behind show the bead's 0.5 mm on both legs
    (more near the corner, where the across-line meets the other leg too); the columns behind the nozzle hold the first leg only where it crosses them."""
    u, v = view_offsets_mm(VIEW_MM, VIEW_PIXELS)
    x, y = 2.0 - v, 1.0 + u  # view -> bed for heading +y
    dist = np.minimum(np.hypot(np.maximum(x - 2.0, 0.0), y) * (x > 2.0) + np.abs(y) * (x <= 2.0),
                      np.hypot(x - 2.0, np.maximum(-y, 0.0)) * (y < 0) + np.abs(x - 2.0) * (y >= 0))
    view = np.zeros((1, VIEW_PIXELS, VIEW_PIXELS, 3), np.float32)
    view[0, ..., 0] = dist <= 0.25
    env = types.SimpleNamespace(task="outline", deposit_view="coverage", routes=_l_route())
    ps = types.SimpleNamespace(slice_index=jnp.array([0]), s=jnp.array([3.0]),
                               sim=types.SimpleNamespace(nozzle_pos=jnp.array([[2.0, 1.0, 0.2]])))
    state = types.SimpleNamespace(obs={PIXELS_KEY: jnp.asarray(view)}, pipeline_state=ps)
    w = np.asarray(flow_probe.path_profile(env)(state))
    d = profile_distances_mm()
    assert w.shape == (1, len(d)) and d[0] > 0.25 and d[-1] < VIEW_MM / 2
    assert (d < 1.0).any() and (d > 1.0).any()  # both legs are read
    clear = np.abs(d - 1.0) >= 0.3  # across-lines (+-0.5 mm) that miss the other leg's bead
    assert clear[d < 1.0].any() and clear[d > 1.0].any()
    np.testing.assert_allclose(w[0, clear], 0.5, atol=2 * VIEW_MM / VIEW_PIXELS)
    assert np.all(w[0] >= 0.5 - 2 * VIEW_MM / VIEW_PIXELS)  # near the corner: the bead and part of the other leg
    cols = np.asarray(flow_probe.column_profile(env)(state))[0]
    _, col_idx = flow_probe.rear_columns_mask()
    behind_corner = u[0, col_idx] < -1.3  # columns the first leg (u in [-1.25, -0.75]) never reaches
    assert behind_corner.any() and np.all(cols[behind_corner] == 0.0)
    with pytest.raises(ValueError, match="needs a height view"):
        flow_probe.path_profile(env, measure="area")
