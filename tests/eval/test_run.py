"""End-to-end simulated runs: the result.json contract, the loop's behaviour, in-hand scenes."""

import json
from dataclasses import replace

import numpy as np
import pytest

from gpatlas.eval.run import RunSpec, run_simulated
from gpatlas.gp.surface import SurfaceParams
from gpatlas.presets import get_preset
from gpatlas.sim.objects import make_object

DESIGN_FIELDS = {"object", "strategy", "seed", "touches", "contacts", "converged",
                 "stop_reason", "max_variance", "paper_rmse_m", "mean_nn_m", "within_tolerance",
                 "tolerance_m", "rmse_m", "chamfer_m",
                 "fscore_1mm", "fscore_5mm", "ci95_coverage", "time_plan_s", "time_update_s",
                 "n_points", "params", "history", "band_max_m"}


def _preset(name="default", touches=4, history=24, **stop):
    p = get_preset(name)
    return p.with_(stop=replace(p.stop, max_touches=touches, **stop),
                   history_resolution=history, surface=SurfaceParams(resolution=40))


@pytest.fixture(scope="module")
def jug_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("jug_run")
    # a low variance target (V_max the goal): the run uses its whole budget of 4 touches
    spec = RunSpec("jug", "max-variance",
                   _preset(touches=4, variance_target=0.02, tolerance_m=None), seed=0)
    return out, run_simulated(spec, make_object("jug"), out)


def test_result_has_every_design_field_and_the_run_files(jug_run):
    out, result = jug_run
    assert DESIGN_FIELDS <= result.keys()
    assert result["touches"] == 4 == len(result["history"])
    assert [h["touch"] for h in result["history"]] == [1, 2, 3, 4]
    for name in ("result.json", "surface.ply", "touches.json", "initial_cloud.ply",
                 "frames.npz", "session.sqlite"):
        assert (out / name).exists(), name
    assert 0 < result["paper_rmse_m"] < 0.05  # metres, not millimetres
    assert 0 < result["z_rms"] < 10  # calibration of the GP's sigma at the true surface
    # the robot's own check: the contacts against the model before each touch
    touches = json.loads((out / "touches.json").read_text())
    z = [t["contact_z_rms"] for t in touches if t["contact_z_rms"] is not None]
    assert 0 < result["touch_z_rms"] == pytest.approx(np.sqrt(np.mean(np.square(z))))
    # a variance-target goal makes no verification touches (StopCriteria.verify_touches)
    assert result["verification_touches"] == result["verification_failures"] == 0


def test_the_touched_model_is_more_certain_where_it_was_touched(jug_run):
    # The max-variance strategy touches where the predicted surface is least certain: on a
    # closed object the surface's max variance drops below the camera view's. Not touch after
    # touch: the amplitude comes from the touches (GPParams.amplitude), and a touch that finds
    # the surface farther from the prediction than σ said widens σ. (On open, thin-walled
    # objects a touch can move the surface into unknown space first: docs/BENCHMARKS.md.)
    _, result = jug_run
    after = [h["max_variance"] for h in result["history"]]  # same grid as the initial value
    assert max(after) < result["initial_max_variance"], (result["initial_max_variance"], after)
    assert after[-1] < 0.75 * result["initial_max_variance"], (result["initial_max_variance"],
                                                                after)
    assert result["paper_rmse_m"] < result["initial_paper_rmse_m"]
    assert result["contacts"] > 0


@pytest.mark.parametrize(("tolerance_m", "converged"), [(0.5, True), (0.001, False)])
def test_band_max_m_is_what_a_tolerance_goal_stops_on(tolerance_m, converged):
    # The wide tolerance is met after a touch or so (its band within 0.5 m); the 1 mm one is
    # not, and the band then reaches farther than it. (No verification touches: the budget
    # of 3 would not hold them.)
    spec = RunSpec("mug", "max-variance", _preset(touches=3, history=0, tolerance_m=tolerance_m,
                                                  verify_touches=0), seed=0)
    result = run_simulated(spec, make_object("mug"))
    assert result["converged"] is converged
    assert (result["band_max_m"] <= tolerance_m) is converged
    assert 0 < result["band_max_m"] < 0.5


def test_same_seed_same_run():
    spec = RunSpec("bowl", "atlas-poke", _preset(touches=2, history=0), seed=3)
    a = run_simulated(spec, make_object("bowl"))
    b = run_simulated(spec, make_object("bowl"))
    keys = ("touches", "contacts", "paper_rmse_m", "max_variance", "n_points")
    assert [a[k] for k in keys] == [b[k] for k in keys]


def test_in_hand_exploration_terminates_and_improves_on_the_initial_view(tmp_path):
    spec = RunSpec("mug", "atlas-poke", _preset(touches=12, history=24), seed=0,
                   scene="in-hand")
    result = run_simulated(spec, make_object("mug"), tmp_path)
    assert result["stop_reason"] in ("max_touches", "converged", "consecutive_failures")
    assert 0.2 < result["reachable_fraction"] < 1.0  # the gripper and table hide a part
    assert (tmp_path / "unreachable.ply").exists()
    # Touching what can be reached makes the reachable surface better known.
    assert result["reachable_error_m"] < result["initial_mean_nn_m"]  # the same kind of mean
    # The report shows the region the probe cannot reach.
    from gpatlas.report import write_run_report

    html = write_run_report(tmp_path, figures=False).read_text()
    assert "unreachable (gripper, table)" in html


@pytest.mark.slow
def test_atlas_strategies_need_fewer_touches_than_random():
    """Statistical: over several objects and seeds, both atlas strategies converge with
    fewer touches than random pokes (paper: ~8 sliding, ~19 poking, ~90 random)."""
    touches = {s: [] for s in ("atlas-slide", "atlas-poke", "random")}
    for obj in ("jug", "bowl"):
        for seed in (0, 1, 2):
            for strategy in touches:
                spec = RunSpec(obj, strategy, _preset("paper", touches=30, history=0), seed)
                touches[strategy].append(run_simulated(spec, make_object(obj))["touches"])
    mean = {s: float(np.mean(v)) for s, v in touches.items()}
    assert mean["atlas-poke"] < mean["random"], mean
    assert mean["atlas-slide"] < mean["random"], mean


def test_the_history_does_not_change_the_touches(tmp_path):
    """Per-touch metrics and frames only read the model: the same touches with and without
    them (the final mesh-sample metrics differ: they draw after the history's samples)."""
    import json

    results, records = [], []
    for h in (24, 0):
        spec = RunSpec("jug", "atlas-poke", _preset(touches=2, history=h), seed=1)
        results.append(run_simulated(spec, make_object("jug"), tmp_path / str(h)))
        records.append([{k: v for k, v in r.items() if not k.startswith("time_")}
                        for r in json.loads((tmp_path / str(h) / "touches.json").read_text())])
    with_history, without = results
    assert len(with_history["history"]) == 2 and "mean_nn_m" in with_history["history"][0]
    assert "mean_nn_m" not in without["history"][0]
    assert len(records[0]) == 2 and records[0] == records[1]
    for key in ("touches", "contacts", "n_points", "max_variance", "paper_rmse_m"):
        assert with_history[key] == without[key], key


def test_the_history_mean_nn_estimates_evaluate_models():
    """The per-touch ``mean_nn_m``: evaluate_model's samples (same generator state), each
    direction's mean over every HISTORY_STRIDE-th of its points in Morton order against all
    of the other set (brute force here); close to evaluate_model's 20,000-point value."""
    from scipy.spatial.distance import cdist

    from gpatlas.eval.metrics import reconstruction_points, spatial_order
    from gpatlas.eval.run import HISTORY_STRIDE, N_RECONSTRUCTION, _TouchHistory, evaluate_model
    from gpatlas.geometry import fibonacci_sphere
    from gpatlas.gp.shape import ShapeModel
    from gpatlas.gp.surface import extract_surface

    model = ShapeModel().fit(0.05 * fibonacci_sphere(300) * np.array([1.0, 0.8, 1.2]))
    surface = extract_surface(model, SurfaceParams(resolution=24))
    gt = 0.05 * fibonacci_sphere(3000)
    history = _TouchHistory(_preset(history=24), gt, np.random.default_rng(5))
    estimate = history._mean_nn(surface)
    drawn = np.random.default_rng(5)
    recon = reconstruction_points(surface, N_RECONSTRUCTION, drawn)
    # it draws what evaluate_model draws: the run's later metrics see the same numbers
    assert history.rng.bit_generator.state == drawn.bit_generator.state
    r_sub = recon[spatial_order(recon)[::HISTORY_STRIDE]]
    g_sub = gt[spatial_order(gt)[::HISTORY_STRIDE]]
    assert len(r_sub) == N_RECONSTRUCTION // HISTORY_STRIDE and len(g_sub) == 300
    brute = 0.5 * (cdist(r_sub, gt).min(axis=1).mean() + cdist(g_sub, recon).min(axis=1).mean())
    assert estimate == pytest.approx(brute, rel=1e-12)
    exact = evaluate_model(model, gt, np.random.default_rng(5), mesh=surface,
                           calibration=False, paper=False)["mean_nn_m"]
    assert exact > 0 and estimate != exact
    assert estimate == pytest.approx(exact, rel=0.02)


