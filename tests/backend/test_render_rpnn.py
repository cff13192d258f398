"""The RPNN renderer: domain checks, and the composition of Monte Carlo and prediction."""

import json

import numpy as np
import pytest
import torch

from rpnn.cli import main

from rpnn.neural.descriptor import DescriptorConfig
from rpnn.errors import RpnnError
from rpnn.neural.model_io import ModelFile
from rpnn.neural.network import NetworkConfig, RadiancePredictor
from rpnn.render import render_path_traced
from rpnn.image_io import read_exr
from rpnn.neural.catalogue import levels_needed, load_for_scene, select_model, shipped_models
from rpnn.neural.domain import check_domain, cloud_size_mfp
from rpnn.neural.plan import AUTO_BOUNCE_SAMPLES, plan_direct_samples
from rpnn.neural.renderer import render_rpnn
from rpnn.scene.build import build_render_scene
from rpnn.scene.format import load_scene_file
from rpnn.volume.procedural import CloudShape, cumulus
from scenes import box_matrix, perspective_camera, scene_dict, write_grid, write_scene

SUN = {"direction": [0.3, 0.6, -0.74], "irradiance": [3.0, 3.0, 3.0], "angle": 0.0}


def _scene(tmp_path, **kwargs):
    values = cumulus(CloudShape(resolution=32, noise_octaves=3), seed=5)
    defaults = dict(density=40.0, albedo=(0.99,) * 3, phase={"type": "henyey_greenstein", "g": 0.857},
                    suns=[SUN], camera=perspective_camera((0, -4.5, 0), (24, 18), focal_length_mm=80.0))
    defaults.update(kwargs)
    path = write_scene(tmp_path, scene_dict(str(write_grid(tmp_path, values)), box_matrix(2.0, 32), **defaults))
    scene_file = load_scene_file(path)
    return scene_file, build_render_scene(scene_file)


def _constant_model(value: float) -> ModelFile:
    """A network whose output is log(1 + value) for every descriptor."""
    network = RadiancePredictor(NetworkConfig(levels=2, width=4))
    with torch.no_grad():
        for p in network.parameters():
            p.zero_()
        network.head[-1].bias.fill_(float(np.log1p(value)))
    domain = {"albedo": [0.98, 1.0], "phase": {"type": "henyey_greenstein", "g": 0.857, "tolerance": 0.02},
              "cloud_size_mfp": [10, 200]}
    return ModelFile(network, DescriptorConfig(levels=2), domain)


def test_zero_prediction_is_the_path_tracers_single_scattering(tmp_path):
    # With L_i = 0 the RPNN image is albedo x direct sun at the first collision: the
    # path tracer with max_bounces = 0 estimates exactly that.
    scene_file, scene = _scene(tmp_path)
    rpnn = render_rpnn(scene, _constant_model(0.0), 256, 1).rgba
    single = render_path_traced(scene, 256, 2, 0).rgba
    assert rpnn[..., 3].mean() > 0.2
    assert rpnn[..., :3].mean() == pytest.approx(single[..., :3].mean(), rel=0.03)


def test_prediction_adds_albedo_times_irradiance(tmp_path):
    scene_file, scene = _scene(tmp_path)
    # One single-scattering sample per network sample: both use the same random
    # streams, so alpha is the fraction of network samples that hit.
    zero = render_rpnn(scene, _constant_model(0.0), 8, 1, direct_samples=1).rgba
    constant = render_rpnn(scene, _constant_model(0.1), 8, 1, direct_samples=1).rgba
    hit = zero[..., 3]  # same seeds: same collisions, so the difference is exactly the prediction
    np.testing.assert_allclose(constant[..., 0] - zero[..., 0], 0.99 * 3.0 * 0.1 * hit, rtol=1e-4, atol=1e-6)


def test_an_explicit_bounce_moves_the_second_scattering_order_to_the_path_tracer(tmp_path):
    # With L_i = 0 and one explicit bounce the image is the path tracer's first two
    # scattering orders (max_bounces = 1), not one: nothing is dropped or counted twice.
    scene_file, scene = _scene(tmp_path)
    # Delta tracking everywhere: the plan's forced pixels are checked on their own below.
    rpnn = render_rpnn(scene, _constant_model(0.0), 64, 1, explicit_bounces=1, adaptive_direct=False).rgba
    double = render_path_traced(scene, 512, 2, 1).rgba[..., :3].mean()
    single = render_path_traced(scene, 512, 3, 0).rgba[..., :3].mean()
    assert double > 1.15 * single
    assert rpnn[..., :3].mean() == pytest.approx(double, rel=0.03)
    # A constant prediction adds at most albedo^2 x irradiance x value where the camera
    # ray collides (the bounce may escape), and nearly that in this thick cloud. One
    # direct sample per network sample: alpha then counts exactly the network's camera rays.
    zero = render_rpnn(scene, _constant_model(0.0), 64, 1, direct_samples=1, explicit_bounces=1).rgba
    constant = render_rpnn(scene, _constant_model(0.1), 64, 1, direct_samples=1, explicit_bounces=1).rgba
    added = constant[..., 0] - zero[..., 0]
    bound = 0.99 ** 2 * 3.0 * 0.1 * zero[..., 3]
    assert np.all(added <= bound + 1e-5)
    assert added.sum() > 0.7 * bound.sum()
    with pytest.raises(RpnnError, match="explicit_bounces"):
        render_rpnn(scene, _constant_model(0.0), 1, 1, explicit_bounces=-1)


def test_forced_scattering_follows_the_pilots_coverage(tmp_path):
    scene_file, scene = _scene(tmp_path)
    plan = plan_direct_samples(scene, 1, 8)
    assert plan.count == 4
    alpha = render_path_traced(scene, 512, 7, 0).rgba[..., 3]  # independent camera rays
    assert alpha[~plan.forced].min() > 0.65  # delta tracked: all 16 pilot rays collided
    assert alpha[plan.forced].min() == 0.0 and alpha[plan.forced].max() > 0.5  # the halo and the edges
    again = plan_direct_samples(scene, 1, 8)  # the pilot is seeded
    assert np.array_equal(again.forced, plan.forced)
    uniform = plan_direct_samples(scene, 1, 8, adaptive=False)
    assert uniform.count == 8 and not uniform.forced.any()
    paper = plan_direct_samples(scene, 1, 1)  # the paper's estimator: one shared collision
    assert paper.count == 1 and not paper.forced.any()


def test_forced_scattering_keeps_every_region_unbiased(tmp_path):
    # With L_i = 0 and one explicit bounce the image is the path tracer's first two
    # orders in every pixel, whichever estimator traced it. An isotropic phase keeps
    # the paths' noise light-tailed.
    scene_file, scene = _scene(tmp_path, phase={"type": "henyey_greenstein", "g": 0.0})
    plan = plan_direct_samples(scene, 1, 8)
    adaptive = render_rpnn(scene, _constant_model(0.0), 128, 1, explicit_bounces=1)
    uniform = render_rpnn(scene, _constant_model(0.0), 128, 1, explicit_bounces=1, adaptive_direct=False)
    reference = render_path_traced(scene, 16384, 9, 1).rgba
    assert adaptive.paths == 128 * 4 * plan.forced.size
    alpha = reference[..., 3]
    regions = {"opaque": ~plan.forced, "edges": plan.forced & (alpha >= 0.05), "thin": plan.forced & (alpha < 0.05)}
    for (name, region), tolerance in zip(regions.items(), (0.04, 0.04, 0.1)):
        assert region.sum() >= 20, name
        assert adaptive.rgba[region, :3].sum() == pytest.approx(reference[region, :3].sum(), rel=tolerance), name
        assert adaptive.rgba[region, 3].sum() == pytest.approx(reference[region, 3].sum(), rel=tolerance), name
    # Half the rays, forced, leave the thin pixels' colour and coverage less noisy than
    # delta tracking at the full count.
    thin = regions["thin"]
    for channels in (slice(0, 3), 3):
        error = {name: np.square(image.rgba[thin, channels] - reference[thin, channels]).mean()
                 for name, image in (("adaptive", adaptive), ("uniform", uniform))}
        assert error["adaptive"] < 0.5 * error["uniform"], channels
    # The paper's estimator keeps one count everywhere.
    paper = render_rpnn(scene, _constant_model(0.0), 4, 1)
    assert paper.paths == 4 * 8 * plan.forced.size


def test_forced_pixels_query_the_network_at_their_forced_scattering(tmp_path):
    # With one explicit bounce and a constant L_i = c the network's term is albedo^2 x
    # irradiance x c x the probability that the camera ray and its bounce both collide.
    # In the pixels the plan forces the query is at the forced first scattering, weighted
    # by its collision estimate sum(w): per region the same expectation as delta-tracked
    # queries everywhere (|z| < 4 over independent passes; leaving out the weight puts
    # the edges at z = 32), and in the thin pixels, where few delta-tracked camera rays
    # collide at all, far less noise per sample. The regions come from one seed's plan;
    # each pass's own pilot may force a few pixels more or fewer at their borders.
    scene_file, scene = _scene(tmp_path, phase={"type": "henyey_greenstein", "g": 0.0})
    plan = plan_direct_samples(scene, 1, 2)

    def network_term(adaptive: bool, samples: int, seed: int) -> np.ndarray:
        # The same seeds with and without the prediction: the difference is exactly its term.
        images = [render_rpnn(scene, _constant_model(c), samples, seed, direct_samples=2, explicit_bounces=1,
                              adaptive_direct=adaptive).rgba[..., 0] for c in (0.0, 0.1)]
        return images[1] - images[0]

    passes, forced_samples, delta_samples = 8, 32, 128
    forced = np.array([network_term(True, forced_samples, 100 + p) for p in range(passes)])
    delta = np.array([network_term(False, delta_samples, 200 + p) for p in range(passes)])
    alpha = render_path_traced(scene, 512, 9, 0).rgba[..., 3]  # independent of both
    thin = plan.forced & (alpha < 0.2)
    regions = {"opaque": ~plan.forced, "edges": plan.forced & ~thin, "thin": thin}
    assert delta[:, thin].sum(1).mean() > 0.005 * delta.sum((1, 2)).mean()  # the thin pixels have light to check
    for name, region in regions.items():
        assert region.sum() >= 20, name
        f, d = forced[:, region].sum(1), delta[:, region].sum(1)
        z = (f.mean() - d.mean()) / np.sqrt(f.var(ddof=1) / passes + d.var(ddof=1) / passes)
        assert abs(z) < 4.0, (name, z)
    per_sample = {name: image[:, thin].var(0, ddof=1).sum() * samples
                  for name, image, samples in (("forced", forced, forced_samples), ("delta", delta, delta_samples))}
    # Summed over the thin pixels (0.56 here; eight passes underrate delta tracking's
    # heavy-tailed variance, so the true ratio is lower).
    assert per_sample["forced"] < 0.7 * per_sample["delta"], per_sample


def test_auto_explicit_bounces_switch_to_one_at_the_documented_sample_count(tmp_path, capsys):
    values = cumulus(CloudShape(resolution=32, noise_octaves=3), seed=5)
    path = write_scene(tmp_path, scene_dict(
        str(write_grid(tmp_path, values)), box_matrix(2.0, 32), density=40.0, albedo=(0.99,) * 3,
        phase={"type": "henyey_greenstein", "g": 0.857}, suns=[SUN],
        camera=perspective_camera((0, -4.5, 0), (12, 9), focal_length_mm=80.0)))

    def render(samples, *bounces):
        out = tmp_path / f"{samples}-{'-'.join(bounces) or 'default'}.exr"
        assert main(["render", str(path), "-o", str(out), "--method", "rpnn", "--samples", str(samples),
                     "--progress", "none", *(["--explicit-bounces", *bounces] if bounces else [])]) == 0
        captured = capsys.readouterr()
        return json.loads(captured.out.strip().splitlines()[-1])["explicit_bounces"], captured.err, read_exr(out)

    below, err, _ = render(AUTO_BOUNCE_SAMPLES - 1)
    assert below == 0 and "0 explicit bounces (auto)" in err
    auto, err, image = render(AUTO_BOUNCE_SAMPLES)
    assert auto == 1 and "1 explicit bounce (auto)" in err
    one, err, explicit = render(AUTO_BOUNCE_SAMPLES, "1")
    assert one == 1 and "(auto)" not in err
    np.testing.assert_array_equal(image, explicit)
    zero, _, paper = render(AUTO_BOUNCE_SAMPLES, "0")
    assert zero == 0 and np.abs(paper - image).max() > 1e-3
    with pytest.raises(SystemExit) as exit_info:
        render(2, "two")
    assert exit_info.value.code == 2 and "auto or a count" in capsys.readouterr().err


@pytest.mark.parametrize("change, message", [
    (dict(phase={"type": "henyey_greenstein", "g": 0.5}), "trained for Henyey-Greenstein g = 0.857"),
    (dict(phase={"type": "mie", "diameter_um": 10.0}), "trained for Henyey-Greenstein"),
    (dict(albedo=(0.8, 0.8, 0.8)), "outside the model's range"),
])
def test_out_of_domain_scenes_are_refused(tmp_path, change, message):
    scene_file, scene = _scene(tmp_path, **change)
    with pytest.raises(RpnnError, match=message):
        check_domain(_constant_model(0.0), scene_file, scene)


def test_cloud_size_outside_training_warns(tmp_path):
    scene_file, scene = _scene(tmp_path, sky=(0.1, 0.1, 0.1), density=1000.0)
    warnings = check_domain(_constant_model(0.0), scene_file, scene)
    assert any("mean free paths" in w for w in warnings)
    assert not any("sky" in w for w in warnings)  # the network predicts the sky's light too


def test_the_model_is_sized_to_the_scene():
    # The coarsest stencil spans 8 x 0.5 x 2^(K-1) mean free paths.
    assert levels_needed(64.0) == 5 and levels_needed(65.0) == 6 and levels_needed(1.0) == 1
    shipped = {(levels, width) for levels, width, _ in shipped_models()}
    assert {(5, 64), (6, 64), (7, 64)} <= shipped
    assert "k5" in select_model(40.0).name and "k6" in select_model(100.0).name
    assert "k7" in select_model(200.0).name and "k10" in select_model(1000.0).name
    assert "k10" in select_model(5000.0).name  # none spans it: the most levels shipped


def test_shipped_model_agrees_with_the_path_tracer(tmp_path):
    scene_file, scene = _scene(tmp_path)
    model, path, warnings = load_for_scene(None, scene_file, scene)
    assert warnings == [] and path == select_model(cloud_size_mfp(scene))
    rpnn = render_rpnn(scene, model, 16, 1).rgba
    reference = render_path_traced(scene, 512, 2, 256).rgba
    assert np.isfinite(rpnn).all()
    # Image means over seeds spread by 1.4% (path tracer) and 0.6% (RPNN), and the RPNN
    # reads about 3% bright here (docs/rpnn.md, "Tests"): 10% is that bias and 4 sigma.
    assert rpnn[..., :3].mean() == pytest.approx(reference[..., :3].mean(), rel=0.10)


@pytest.mark.parametrize("degrees, backlit", [(30.0, True), (60.0, False), (150.0, False)])
def test_backlit_suns_warn(tmp_path, degrees, backlit):
    # The camera looks along +Y; the sun sits `degrees` off that axis (behind the cloud when small).
    toward_sun = [0.0, np.cos(np.radians(degrees)), np.sin(np.radians(degrees))]
    sun = {"direction": [-c for c in toward_sun], "irradiance": [3.0] * 3, "angle": 0.0}
    scene_file, scene = _scene(tmp_path, suns=[SUN, sun])
    warnings = check_domain(_constant_model(0.0), scene_file, scene)
    assert any("backlit" in w for w in warnings) == backlit
