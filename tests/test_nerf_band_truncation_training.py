"""Band-truncated training batches: the share and range of the random low-pass masks."""

import pytest
import torch

from latitude_edge.nerf.config import FieldConfig
from latitude_export.cli import main as export_main
from latitude_export.nerf_training.trainer import TrainSettings, band_truncation_weights


def _draws(settings: TrainSettings, n: int = 4000):
    g = torch.Generator().manual_seed(3)
    config = FieldConfig.edge(10)
    return [band_truncation_weights(config, settings, g) for _ in range(n)], config


def test_no_truncation_renders_every_batch_at_full_band_without_drawing():
    g = torch.Generator().manual_seed(3)
    before = g.get_state()
    assert band_truncation_weights(FieldConfig.edge(10), TrainSettings(), g) == (None, None)
    assert torch.equal(g.get_state(), before)  # the batches' random draws are those of an upstream run


def test_truncated_share_and_masks():
    draws, config = _draws(TrainSettings(band_truncation=0.5, band_truncation_min=0.4))
    truncated = [(x, d) for x, d in draws if x is not None]
    assert all(d is not None for _, d in truncated)
    assert abs(len(truncated) / len(draws) - 0.5) < 0.03
    kept = torch.stack([x for x, _ in truncated]).sum(1)
    # Prefix masks from bands 0..4 (k <= 0.4 L = 4.8) to all 12, each count drawn.
    for x, d in truncated:
        n = int(x.sum())
        assert torch.equal(x, torch.cat([torch.ones(n), torch.zeros(config.xyz_bands - n)]))
        nd = int(d.sum())
        assert torch.equal(d, torch.cat([torch.ones(nd), torch.zeros(config.dir_bands - nd)]))
    assert int(kept.min()) == 5 and int(kept.max()) == 12
    assert set(kept.tolist()) == set(range(5, 13))


def test_power_two_draws_the_narrow_masks_more_often():
    # f = 0.4 + 0.6 u^P: P(f <= 0.6) = 3^(-1/P), 1/3 at P = 1 and 0.577 at P = 2.
    for power, expected in ((1.0, 1 / 3), (2.0, 3 ** -0.5)):
        draws, config = _draws(TrainSettings(band_truncation=1.0, band_truncation_min=0.4, band_truncation_power=power))
        narrow = sum(int(x.sum()) <= int(0.6 * config.xyz_bands) for x, _ in draws) / len(draws)
        assert abs(narrow - expected) < 0.03, (power, narrow)


def test_every_batch_truncated_at_share_one():
    draws, _ = _draws(TrainSettings(band_truncation=1.0, band_truncation_min=0.9), 200)
    assert all(x is not None and int(x.sum()) >= 11 for x, _ in draws)


@pytest.mark.parametrize("flag, message", [(["--band-truncation", "1.5"], "expected shares in [0, 1]"),
                                           (["--band-truncation-min", "-0.1"], "expected shares in [0, 1]"),
                                           (["--band-truncation-power", "0"], "expected a positive exponent")])
def test_train_nerf_refuses_band_truncation_settings_out_of_range(tmp_path, capsys, flag, message):
    rc = export_main(["train-nerf", "--data", str(tmp_path), "--grid", "1", "1", "--out", str(tmp_path / "o"), *flag])
    assert rc == 2
    assert message in capsys.readouterr().err
