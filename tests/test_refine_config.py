"""RefineConfig validation, presets and the ablation methods."""

import pytest

from latitude_edge.refine import METHODS, PRESETS, RefineConfig, method_config, preset


def test_paper_preset_is_the_published_budget():
    p = preset("paper")
    assert (p.steps, p.rays_per_step, p.coarse_samples, p.fine_samples) == (500, 2048, 256, 512)
    assert (p.schedule, p.alpha0, p.band_update_every, p.parametrisation) == ("tdlf", None, 50, "tangent")
    assert (p.lr, p.lr_decay_base, p.lr_decay_steps) == (0.01, 0.8, 100.0)
    assert p.band_schedule().weights(10, 0).tolist() == [1.0] * 5 + [0.0] * 5  # k <= 0.4 L


def test_edge_preset_is_smaller_and_stops_on_convergence():
    e, p = PRESETS["edge"], PRESETS["paper"]
    assert e.steps * e.rays_per_step * (e.coarse_samples + e.fine_samples) < p.steps * p.rays_per_step * 768 / 100
    assert e.convergence and e.schedule == "tdlf"


def test_overrides_and_round_trip():
    c = preset("edge", steps=40, sampling="interest_regions")
    assert c.steps == 40 and c.sampling == "interest_regions"
    assert RefineConfig.from_dict(c.to_dict()) == c


def test_with_steps_caps_the_step_dependent_settings():
    edge = preset("edge", min_steps=30)
    short = edge.with_steps(4)
    assert (short.steps, short.min_steps, short.band_update_every, short.precise_from_step) == (4, 4, 4, 2)
    assert short.replace(steps=edge.steps, min_steps=30, band_update_every=edge.band_update_every,
                         precise_from_step=edge.precise_from_step) == edge  # nothing else changed
    long = edge.with_steps(1000)
    assert (long.steps, long.min_steps, long.band_update_every, long.precise_from_step) == (1000, 30, edge.band_update_every, 500)
    assert preset("paper").with_steps(10).precise_from_step is None
    with pytest.raises(ValueError, match="refine.steps"):
        edge.with_steps(0)


def test_stretched_follows_the_same_curve_over_more_steps():
    edge = preset("edge")
    long = edge.stretched(3)
    assert (long.steps, long.min_steps, long.precise_from_step) == (900, 600, 450)
    for k in (0, 40, 150, 299):
        assert long.lr_decay_base ** (3 * k / long.lr_decay_steps) == pytest.approx(edge.lr_decay_base ** (k / edge.lr_decay_steps))
        assert long.band_schedule().weights(10, 3 * k).tolist() == edge.band_schedule().weights(10, k).tolist()
    assert long.replace(steps=300, lr_decay_steps=60.0, band_update_every=20, precise_from_step=150, min_steps=200) == edge
    assert preset("paper").stretched(2).precise_from_step is None
    with pytest.raises(ValueError, match="stretch factor"):
        edge.stretched(0)


def test_thorough_preset_is_edge_stretched_with_more_rays():
    assert preset("thorough") == preset("edge").stretched(3).replace(rays_per_step=512, average_last_steps=90)
    assert preset("edge").average_last_steps == 0


@pytest.mark.parametrize("key, value, message", [
    ("steps", 0, "refine.steps"),
    ("lr", -1.0, "refine.lr"),
    ("schedule", "cosine", "refine.schedule"),
    ("parametrisation", "quaternion", "refine.parametrisation"),
    ("appearance", "first", "refine.appearance"),
    ("translation_unit_m", 0.0, "refine.translation_unit_m"),
    ("average_last_steps", -1, "refine.average_last_steps"),
])
def test_bad_values_name_the_key(key, value, message):
    with pytest.raises(ValueError, match=message):
        RefineConfig(**{key: value})


def test_index_appearance_needs_an_index_and_unknown_keys_are_rejected():
    with pytest.raises(ValueError, match="appearance_index"):
        RefineConfig(appearance="index")
    with pytest.raises(ValueError, match=r"daemon\.refine: unknown key\(s\) \['stepz'\]"):
        RefineConfig.from_dict({"stepz": 3}, where="daemon.refine")
    with pytest.raises(ValueError, match="refine preset"):
        preset("fast")


def test_methods_switch_parametrisation_and_schedule_only():
    base = preset("edge", rays_per_step=99)
    assert method_config("latitude", base).schedule == "tdlf"
    manifold, inerf = method_config("manifold", base), method_config("inerf", base)
    assert (manifold.parametrisation, manifold.schedule) == ("tangent", "full")
    assert (inerf.parametrisation, inerf.schedule) == ("matrix", "full")
    assert all(method_config(m, base).rays_per_step == 99 for m in METHODS)
    assert method_config("barf", base.replace(alpha0=0.3)).alpha0 is None  # alpha0 belongs to the tdlf schedule
